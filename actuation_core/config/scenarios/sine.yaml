# Sec. 4.2 of the paper: 30 mm step demand at t = 0, 15 kN amplitude sine air load, period 2 s, from 1 s.
# A ROS 2 parameter file, layered on top of config/system.yaml.
surface_plant:
  ros__parameters:
    load:
      profile: sine
      amplitude: 15000.0
      period: 2.0
      start: 1.0
      stop: 0.0
sync_controller:
  ros__parameters:
    demand:
      profile: step
      amplitude: 0.03
      time: 0.0
