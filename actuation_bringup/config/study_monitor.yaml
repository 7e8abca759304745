# The fault monitor's Monte Carlo (monitor_thresholds): every physical parameter of the HA, the EHA
# and the surface independently uniform within +-10 % of Table 5, every scenario under every
# controller; the controller and the monitor keep the nominal model. monitor_thresholds runs it
# three times (nominal plant, derivation plants, fresh validation plants) and adds the plant faults:
#   .venv/lib/actuation_bringup/monitor_thresholds -o bags_out/thresholds
# (the passive mode's bypass damping is no property of the healthy plant and stays nominal)
design: monte_carlo
scenarios: [square, sine, step, identification]
controllers: [pid, integrated_fuzzy, robust]
duration: 5.0
seed: 1
samples: 200
parameters:
  K_i:          {keys: [ha_plant.ha.servo_valve.opening_gain], uniform: [0.9, 1.1]}
  K_q:          {keys: [ha_plant.ha.servo_valve.flow_gain], uniform: [0.9, 1.1]}
  K_c:          {keys: [ha_plant.ha.servo_valve.pressure_gain], uniform: [0.9, 1.1]}
  A_h:          {keys: [ha_plant.ha.cylinder.area], uniform: [0.9, 1.1]}
  E_h:          {keys: [ha_plant.ha.cylinder.bulk_modulus], uniform: [0.9, 1.1]}
  V_h:          {keys: [ha_plant.ha.cylinder.volume], uniform: [0.9, 1.1]}
  m_h:          {keys: [ha_plant.ha.cylinder.rod_mass], uniform: [0.9, 1.1]}
  B_h:          {keys: [ha_plant.ha.cylinder.viscous_damping], uniform: [0.9, 1.1]}
  C_hl:         {keys: [ha_plant.ha.cylinder.leakage], uniform: [0.9, 1.1]}
  K_ha:         {keys: [ha_plant.ha.transmission_stiffness], uniform: [0.9, 1.1]}
  L_e:          {keys: [eha_plant.eha.motor.inductance], uniform: [0.9, 1.1]}
  R_e:          {keys: [eha_plant.eha.motor.resistance], uniform: [0.9, 1.1]}
  K_e:          {keys: [eha_plant.eha.motor.back_emf_constant], uniform: [0.9, 1.1]}
  J_m:          {keys: [eha_plant.eha.motor.inertia], uniform: [0.9, 1.1]}
  B_m:          {keys: [eha_plant.eha.motor.damping], uniform: [0.9, 1.1]}
  K_m:          {keys: [eha_plant.eha.motor.torque_constant], uniform: [0.9, 1.1]}
  V_p:          {keys: [eha_plant.eha.pump.displacement], uniform: [0.9, 1.1]}
  A_e:          {keys: [eha_plant.eha.cylinder.area], uniform: [0.9, 1.1]}
  E_e:          {keys: [eha_plant.eha.cylinder.bulk_modulus], uniform: [0.9, 1.1]}
  V_e:          {keys: [eha_plant.eha.cylinder.volume], uniform: [0.9, 1.1]}
  m_e:          {keys: [eha_plant.eha.cylinder.rod_mass], uniform: [0.9, 1.1]}
  B_e:          {keys: [eha_plant.eha.cylinder.viscous_damping], uniform: [0.9, 1.1]}
  C_el:         {keys: [eha_plant.eha.cylinder.leakage], uniform: [0.9, 1.1]}
  K_eha:        {keys: [eha_plant.eha.transmission_stiffness], uniform: [0.9, 1.1]}
  m_d:          {keys: [surface_plant.surface.mass], uniform: [0.9, 1.1]}
  B_d:          {keys: [surface_plant.surface.damping], uniform: [0.9, 1.1]}
  K_d:          {keys: [surface_plant.surface.aero_stiffness], uniform: [0.9, 1.1]}
