# Demand of the identification scenario (`run --scenario identification`; an FCC can fly it with
# `run --scenario identification --fcc-profile <this file>`). Format: actuation_bringup/fcc_profile.py.
# A gentle start, two chirps (0.5-6 Hz and 1-8 Hz, beyond the position loops' 0.8 Hz so the commands
# and pressures move fast), and steps of both signs between them; the scenario adds a load sweep
# (steps, ramps and a chirp of the air load, actuation_bringup/scenarios.py). Steps of at most 30 mm
# at 100 Hz stay below the controller's demand.max_rate (5 m/s).
rate: 100.0
segments:
  - {type: hold, duration: 0.2}
  - {type: ramp, position: 0.010, duration: 0.3}
  - {type: sine_sweep, amplitude: 0.004, f0: 0.5, f1: 6.0, duration: 1.5}
  - {type: step, position: 0.025, duration: 0.4}
  - {type: step, position: -0.005, duration: 0.4}
  - {type: ramp, position: 0.015, duration: 0.4}
  - {type: sine_sweep, amplitude: 0.006, f0: 1.0, f1: 8.0, duration: 1.3}
  - {type: step, position: 0.0, duration: 0.5}
