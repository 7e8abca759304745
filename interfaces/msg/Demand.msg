# Position demand X_r for the control surface, from a flight-control computer (FCC) on /fcc/demand.

std_msgs/Header header   # stamp: time the demand was issued (simulation or wall time) [s]
uint64 seq               # +1 per demand from one sender
float64 position         # demanded surface position X_r [m]
