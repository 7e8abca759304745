# Equivalent air load on the control surface, published by surface_plant on /surface/load.

std_msgs/Header header   # stamp: start of the step over which the load is held [s]
uint64 seq               # +1 per step
float64 force            # F_L [N], positive opposes positive surface displacement
string profile           # name of the load profile that produced it ("square", "sine", "constant", "none", "topic")
