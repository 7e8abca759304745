# The plants of the table in issue 11 (controllers on their nominal model), for every controller.
#   .venv/lib/actuation_bringup/study run actuation_bringup/config/study_issue.yaml -o study_out/issue
report: issue_table
design: oat
scenarios: [square, sine]
controllers: [pid, integrated_fuzzy, robust]
duration: 5.0
parameters:
  ha_leakage:   {keys: [ha_plant.ha.cylinder.leakage], levels: [0.5, 0.9, 1.1, 2.0]}
  eha_leakage:  {keys: [eha_plant.eha.cylinder.leakage], levels: [0.9, 1.1]}
  K_q:          {keys: [ha_plant.ha.servo_valve.flow_gain], levels: [0.9]}
  K_c:          {keys: [ha_plant.ha.servo_valve.pressure_gain], levels: [1.2]}
  bulk_modulus: {keys: [ha_plant.ha.cylinder.bulk_modulus, eha_plant.eha.cylinder.bulk_modulus], levels: [0.7]}
  R_e:          {keys: [eha_plant.eha.motor.resistance], levels: [1.2]}
  K_m:          {keys: [eha_plant.eha.motor.torque_constant], levels: [0.9]}
  inductance:   {keys: [eha_plant.eha.motor.model_inductance], values: [true]}
  ha_valve_jam: {values: [{ha_plant.fault.kind: valve_jam, ha_plant.fault.time: 2.0}]}
