# A fault injected or detected, on /faults, so that every fault is in the bag and in the analysis.
# The severity says what the event does to the run's verdict (the worst one over the run wins):
# INFO leaves a run nominal, DEGRADED makes it degraded (it completed, but the user must know),
# INVALID makes it invalid (the physics or the record cannot be trusted).

uint8 SEVERITY_INFO=0      # e.g. an operator's mode or controller change
uint8 SEVERITY_DEGRADED=1  # e.g. an injected or detected plant fault, a node stood in for, a sensor fault
uint8 SEVERITY_INVALID=2   # e.g. traffic from outside the run, a non-finite value in the lock-step

std_msgs/Header header   # stamp: simulation time of the event [s]
string source            # node that reports it
string kind              # e.g. "node_killed", "message_drop", "sensor_bias", "valve_jam", "mode_change"
string target            # node, topic or actuator concerned
string detail            # human-readable description, with values and units
uint8 severity           # one of SEVERITY_*
uint64 run_id            # run the event belongs to (the reporting node's current run; 0: before any run)
