# Issue 11's valve jam (HA spool stuck at 2.0 s, the square load's release) with the fault monitor
# acting (the default) and switched off, for every controller (docs/monitoring.md, "The valve jam
# under the robust controller").
#   .venv/lib/actuation_bringup/study run actuation_bringup/config/study_jam.yaml -o study_out/jam
design: oat
scenarios: [square, sine]
controllers:
  - pid
  - integrated_fuzzy
  - robust
  - {label: pid_unmonitored, controller: pid, set: {monitor.enabled: false}}
  - {label: integrated_fuzzy_unmonitored, controller: integrated_fuzzy, set: {monitor.enabled: false}}
  - {label: robust_unmonitored, controller: robust, set: {monitor.enabled: false}}
duration: 5.0
parameters:
  ha_valve_jam: {values: [{ha_plant.fault.kind: valve_jam, ha_plant.fault.time: 2.0}]}
