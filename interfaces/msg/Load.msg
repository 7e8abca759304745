# Equivalent air load on the control surface, published by surface_plant on /surface/load.

std_msgs/Header header   # stamp: start of the step over which the load is held [s]
uint64 seq               # +1 per step
uint64 run_id            # id of the run this message belongs to (random, new at every /sim/start, drawn by
                         # surface_plant); nodes reject messages of another run (docs/interface.md: run integrity)
float64 force            # F_L [N], positive opposes positive surface displacement
string profile           # name of the load profile that produced it ("square", "sine", "constant", "none", "topic")
