# One at a time, every uncertain plant parameter at +-20 % and the armature inductance modelled
# (the issue-11 targets). Controllers on their nominal model; the first controller is the baseline.
#   .venv/lib/actuation_bringup/study run actuation_bringup/config/study_oat.yaml -o study_out/oat
report: one_at_a_time
design: oat
scenarios: [square, sine]
controllers: [pid, integrated_fuzzy, robust]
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
