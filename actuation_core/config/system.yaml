# Parameters of the dissimilar redundant HA/EHA actuation system, SI units.
# Physical values: Table 5 of Ur Rehman et al., "Motion synchronization in a dual redundant HA/EHA
# system by using a hybrid integrated intelligent control design" (Chinese J. Aeronautics, 2016).
#
# ROS 2 --params-file layout. Everything sits under /** so that every node reads the same values:
# ha_plant uses ha.*, eha_plant eha.*, surface_plant surface.*, and sync_controller reads ha.* and
# eha.* as the nominal models of its feed-forward (override them in a sync_controller section to
# study model uncertainty). Node-specific settings go in sections named after the node.
# (rcl's parser does not accept YAML anchors/aliases, so the cylinder is written out twice.)

/**:
  ros__parameters:
    ha:
      servo_valve:
        opening_gain: 3.04e-3       # K_i [m/A]
        flow_gain: 2.7              # K_q [m^2/s]
        pressure_gain: 1.75e-11     # K_c [m^3/(s*Pa)]
      cylinder:
        area: 1.47e-3               # A_h [m^2]
        bulk_modulus: 8.0e+8        # E_h [Pa]
        volume: 1.47e-4             # V_h [m^3]
        rod_mass: 55.0              # m_h [kg]
        viscous_damping: 1.0e+4     # B_h [N*s/m]
        leakage: 1.0e-11            # C_hl [m^3/(s*Pa)]
      transmission_stiffness: 1.0e+8  # K [N/m]; the value is missing from Table 5
      damping_mode:
        coefficient: 5.0e+4         # passive (A/P) mode: bypassed-cylinder damping [N*s/m]; not in the paper
    eha:
      motor:
        inductance: 3.36e-3         # L_e [H]
        resistance: 0.245           # R_e [ohm]
        back_emf_constant: 0.215    # K_e [V*s/rad]
        inertia: 1.6e-3             # J_m [kg*m^2]
        damping: 6.0e-4             # B_m [N*m*s/rad]
        torque_constant: 0.179      # K_m [N*m/A]
        model_inductance: false     # the paper neglects L_e
      pump:
        displacement: 1.0e-6        # V [m^3/rev]
      cylinder:
        area: 1.47e-3               # A_e [m^2]
        bulk_modulus: 8.0e+8        # E_e [Pa]
        volume: 1.47e-4             # V_e [m^3]
        rod_mass: 55.0              # m_e [kg]
        viscous_damping: 1.0e+4     # B_e [N*s/m]
        leakage: 1.0e-11            # C_el [m^3/(s*Pa)]
      transmission_stiffness: 1.0e+8  # K [N/m]
      damping_mode:
        coefficient: 5.0e+4         # passive (A/P) mode: bypassed-cylinder damping [N*s/m]; not in the paper
    surface:
      mass: 600.0                   # m_d [kg]
      damping: 2300.0               # B_d [N*s/m] (Table 5 prints N*m*s/rad)
      aero_stiffness: 9.14e+5       # K_d [N/m]
