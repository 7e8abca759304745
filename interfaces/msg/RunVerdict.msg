# The verdict of one run, on /run/verdict: published once by the runner when the run is over
# (reliable, transient_local), and recorded in the bag like every other topic. The worst reason wins;
# what each verdict and reason kind means is in docs/interface.md (from actuation_core.verdict).

uint8 VERDICT_NOMINAL=0    # completed; nothing the user must know happened (exit code 0)
uint8 VERDICT_DEGRADED=1   # completed, but e.g. a fault fired, a node was stood in for, stopped early (exit 3)
uint8 VERDICT_INVALID=2    # the physics or the record cannot be trusted (exit 4)
uint8 VERDICT_FAILED=3     # the run did not complete (exit 1)

std_msgs/Header header     # stamp: simulation time the run reached [s]
uint64 run_id              # the run's id (0: not known to the runner)
uint8 verdict              # one of VERDICT_*
string verdict_name        # "nominal", "degraded", "invalid" or "failed"
int32 exit_code            # the runner's exit code for this verdict
float64 duration           # simulated time the run was asked to last [s]
float64 reached            # simulated time the run reached [s]
string[] reason_level      # per reason: "info", "degraded", "invalid" or "failed"
string[] reason_kind       # per reason: its kind, e.g. "stopped_early", "record_lost", "fault"
string[] reason_source     # per reason: who found it, e.g. "runner", "recorder", "surface_plant"
string[] reason_detail     # per reason: one line, with values and units
