# The 30 mm step demand at t = 0 alone, no air load. A ROS 2 parameter file, layered on top of
# config/system.yaml.
surface_plant:
  ros__parameters:
    load:
      profile: none
sync_controller:
  ros__parameters:
    demand:
      profile: step
      amplitude: 0.03
      time: 0.0
