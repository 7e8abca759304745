# Coupling message, surface -> actuators (/surface/interface_trajectory): the surface position solved
# for the step [t0, t0 + step] at the nodes t_j = t0 + j*step/nodes, j = 1..nodes (linear in between).
# A message with nodes = 0 starts a run (run_id: the new run's id): actuators reset, publish their state at
# header.stamp and their map for the first step. A node in a run accepts a start only from the same master
# (same upper 32 bits of run_id), never the start of its current run again.

std_msgs/Header header   # stamp: end of the step t0 + step [s]
uint64 seq               # +1 per step
uint64 run_id            # id of the run this message belongs to (random, new at every /sim/start, drawn by
                         # surface_plant); nodes reject messages of another run (docs/interface.md: run integrity)
float64 step             # step length [s]
uint32 nodes             # M
float64[] position       # x_d at the M nodes [m]
float64 next_step        # length of the next step [s]
uint32 next_nodes        # M of the next step; 0: the run ends here (publish the final state, no map)
string[] stood_in        # actuators ("ha", "eha") surface_plant stands in for in this run: each must stay
                         # silent until the next run starts (its late messages are ignored)
