# Commands of both actuators for one control step, published by sync_controller on /actuators/command.
# The values are held (zero-order hold) over [header.stamp, header.stamp + step].

std_msgs/Header header   # stamp: simulation time t_k at which the step starts [s]
uint64 seq               # +1 per command, starts at 0
uint64 run_id            # id of the run this message belongs to (random, new at every /sim/start, drawn by
                         # surface_plant); nodes reject messages of another run (docs/interface.md: run integrity)
float64 step             # length of the step this command is held for [s]
float64 ha_current       # HA servo-valve current I_s [A]
float64 eha_voltage      # EHA motor voltage U_e [V]
uint8 ha_mode            # ActuatorState.MODE_ACTIVE or MODE_DAMPING (passive: bypassed cylinder)
uint8 eha_mode           # same for the EHA
