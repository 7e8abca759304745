# Monte Carlo: every parameter independently uniform +-10 % (the issue-11 targets).
#   .venv/lib/actuation_bringup/study run actuation_bringup/config/study_mc.yaml -o study_out/mc
# The robust controller was tuned on the one-at-a-time study and on seed 1; this file's seed is
# the reporting seed.
report: monte_carlo
design: monte_carlo
scenarios: [square, sine]
controllers: [pid, integrated_fuzzy, robust]
duration: 5.0
seed: 2026
samples: 1000
parameters:
  ha_leakage:   {keys: [ha_plant.ha.cylinder.leakage], uniform: [0.9, 1.1]}
  eha_leakage:  {keys: [eha_plant.eha.cylinder.leakage], uniform: [0.9, 1.1]}
  K_q:          {keys: [ha_plant.ha.servo_valve.flow_gain], uniform: [0.9, 1.1]}
  K_c:          {keys: [ha_plant.ha.servo_valve.pressure_gain], uniform: [0.9, 1.1]}
  ha_bulk_modulus:  {keys: [ha_plant.ha.cylinder.bulk_modulus], uniform: [0.9, 1.1]}
  eha_bulk_modulus: {keys: [eha_plant.eha.cylinder.bulk_modulus], uniform: [0.9, 1.1]}
  R_e:          {keys: [eha_plant.eha.motor.resistance], uniform: [0.9, 1.1]}
  K_m:          {keys: [eha_plant.eha.motor.torque_constant], uniform: [0.9, 1.1]}
  J_m:          {keys: [eha_plant.eha.motor.inertia], uniform: [0.9, 1.1]}
  K:            {keys: [ha_plant.ha.transmission_stiffness, eha_plant.eha.transmission_stiffness], uniform: [0.9, 1.1]}
