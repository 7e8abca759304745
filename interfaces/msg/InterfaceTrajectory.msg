# Coupling message, surface -> actuators (/surface/interface_trajectory): the surface position solved
# for the step [t0, t0 + step] at the nodes t_j = t0 + j*step/nodes, j = 1..nodes (linear in between).
# A message with nodes = 0 starts the run: actuators publish their state at header.stamp.

std_msgs/Header header   # stamp: end of the step t0 + step [s]
uint64 seq               # +1 per step
float64 step             # step length [s]
uint32 nodes             # M
float64[] position       # x_d at the M nodes [m]
float64 next_step        # length of the next step [s]
