# Position demand X_r for the control surface, from a flight-control computer (FCC) on /fcc/demand.
# One FCC at a time is in control (see sync_controller.demand.FCCDemand): the first source accepted,
# until it has been silent for demand.timeout.

std_msgs/Header header   # stamp: simulated time (/clock) the demand is for; not ahead of the controller's time by more than demand.stamp_tolerance, not older than the last accepted demand; 0: time of reception [s]
uint64 seq               # +1 per demand from one source, from 0; a gap counts as lost demands
float64 position         # demanded surface position X_r [m]
string source            # name of the sending FCC (required, e.g. its node name); demands of another source are rejected while this one is in control
