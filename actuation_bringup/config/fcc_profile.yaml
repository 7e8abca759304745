# Example demand profile of the FCC emulator (actuation_bringup/fcc_profile.py documents the format).
rate: 100.0                 # demands per simulated second [Hz]
segments:
  - {type: hold, duration: 0.2}
  - {type: step, position: 0.02, duration: 1.3}      # 20 mm step
  - {type: ramp, position: -0.01, duration: 1.0}     # to -10 mm in 1 s
  - {type: hold, duration: 0.5}
  - {type: sine_sweep, amplitude: 0.004, f0: 0.5, f1: 3.0, duration: 2.0}
