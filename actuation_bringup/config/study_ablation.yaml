# What each design choice of the robust controller buys: the one-at-a-time +-20 % plants under the
# robust controller with one choice undone at a time (robust.* parameters, docs/robustness.md).
#   .venv/lib/actuation_bringup/study run actuation_bringup/config/study_ablation.yaml -o study_out/ablation
report: ablation
design: oat
scenarios: [square, sine]
controllers:
  - pid
  - robust
  - {label: no_estimation, controller: robust, set: {robust.adapt.ha: false}}
  - {label: eha_estimation, controller: robust, set: {robust.adapt.eha: true}}
  - {label: full_pressure_terms, controller: robust, set: {robust.feedforward.pressure_fraction: 1.0}}
  - {label: no_prefilter, controller: robust, set: {robust.trajectory.prefilter: 0.0}}
  - {label: force_loop_split, controller: robust, set: {robust.force.ha_share: 0.8}}
  - {label: no_force_loop, controller: robust, set: {robust.force.kp: 0.0, robust.force.ki: 0.0}}
  - {label: force_gain_half, controller: robust, set: {robust.force.kp: 6.0e-6, robust.force.ki: 1.0e-3}}
  - {label: force_gain_x2, controller: robust, set: {robust.force.kp: 2.4e-5, robust.force.ki: 4.0e-3}}
duration: 5.0
parameters:
  ha_leakage:   {keys: [ha_plant.ha.cylinder.leakage], levels: [0.8, 1.2]}
  eha_leakage:  {keys: [eha_plant.eha.cylinder.leakage], levels: [0.8, 1.2]}
  K_q:          {keys: [ha_plant.ha.servo_valve.flow_gain], levels: [0.8, 1.2]}
  K_c:          {keys: [ha_plant.ha.servo_valve.pressure_gain], levels: [0.8, 1.2]}
  ha_bulk_modulus:  {keys: [ha_plant.ha.cylinder.bulk_modulus], levels: [0.8, 1.2]}
  eha_bulk_modulus: {keys: [eha_plant.eha.cylinder.bulk_modulus], levels: [0.8, 1.2]}
  R_e:          {keys: [eha_plant.eha.motor.resistance], levels: [0.8, 1.2]}
  K_m:          {keys: [eha_plant.eha.motor.torque_constant], levels: [0.8, 1.2]}
  J_m:          {keys: [eha_plant.eha.motor.inertia], levels: [0.8, 1.2]}
  K:            {keys: [ha_plant.ha.transmission_stiffness, eha_plant.eha.transmission_stiffness], levels: [0.8, 1.2]}
  inductance:   {keys: [eha_plant.eha.motor.model_inductance], values: [true]}
