# Coupling message, surface -> actuators (/surface/interface_trajectory): the surface position solved
# for the step [t0, t0 + step] at the nodes t_j = t0 + j*step/nodes, j = 1..nodes (linear in between).
# A message with nodes = 0 starts the run: actuators reset, publish their state at header.stamp and
# their map for the first step.

std_msgs/Header header   # stamp: end of the step t0 + step [s]
uint64 seq               # +1 per step
float64 step             # step length [s]
uint32 nodes             # M
float64[] position       # x_d at the M nodes [m]
float64 next_step        # length of the next step [s]
uint32 next_nodes        # M of the next step; 0: the run ends here (publish the final state, no map)
