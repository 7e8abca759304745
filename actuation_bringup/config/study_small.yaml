# A small grid (9 plants): HA leakage and K_q at -20 %, nominal, +20 %; 2 s of the square scenario.
#   .venv/lib/actuation_bringup/study run actuation_bringup/config/study_small.yaml -o study_out/small
design: grid
scenarios: [square]
controllers: [pid, robust]
duration: 2.0
parameters:
  ha_leakage: {keys: [ha_plant.ha.cylinder.leakage], levels: [0.8, 1.0, 1.2]}
  K_q:        {keys: [ha_plant.ha.servo_valve.flow_gain], levels: [0.8, 1.0, 1.2]}
