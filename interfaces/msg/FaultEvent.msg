# A fault injected or detected, on /faults, so that every fault is in the bag and in the analysis.

std_msgs/Header header   # stamp: simulation time of the event [s]
string source            # node that reports it
string kind              # e.g. "node_killed", "message_drop", "sensor_bias", "valve_jam", "mode_change"
string target            # node, topic or actuator concerned
string detail            # human-readable description, with values and units
