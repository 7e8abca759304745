# Sec. 4.1 of the paper: 30 mm step demand at t = 0, 15 kN square-wave air load, period 2 s, 50 % duty,
# acting from 1 s to 5 s. A ROS 2 parameter file, layered on top of config/system.yaml (the runner,
# the launch files of actuation_bringup and the monolithic reference all read this one file).
surface_plant:
  ros__parameters:
    load:
      profile: square
      amplitude: 15000.0
      period: 2.0
      start: 1.0
      stop: 5.0
      duty: 0.5
sync_controller:
  ros__parameters:
    demand:
      profile: step
      amplitude: 0.03
      time: 0.0
