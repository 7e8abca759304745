# Status of the simulation master (surface_plant) on /sim/status, about once per wall-clock second and at every change.

uint8 STATE_WAITING=0    # waiting for peers or for start
uint8 STATE_RUNNING=1
uint8 STATE_FINISHED=2
uint8 STATE_FAILED=3

std_msgs/Header header   # stamp: simulation time [s]
uint8 state              # one of STATE_*
uint64 run_id            # id of the current (or last) run, new at every /sim/start; 0 before the first
string pacing            # "fast" or "realtime"
float64 duration         # scenario length [s]
float64 real_time_factor # simulated seconds per wall-clock second since start
float64 lag              # realtime pacing: how far simulated time is behind wall-clock time x speed, now [s]
float64 lag_max          # realtime pacing: the largest lag of the run so far [s]
float64 lag_median       # realtime pacing: median of the lag at each step of the run so far [s]
float64 lag_p99          # realtime pacing: its 99th percentile [s]
float64 max_lag          # realtime pacing: the bound sim.max_lag [s]; a lag past it is a realtime_lag /faults event
string on_lag            # realtime pacing: what a lag past max_lag does (sim.on_lag): warn, degrade or stop
uint64 steps             # exchange steps done in the run so far
float64 step_time_median # wall-clock time of one exchange step (its start published to its solution, pacer wait excluded), median so far [s]
float64 step_time_p99    # the same, 99th percentile [s] (quantiles within 1.2 %)
float64 step_time_max    # the same, largest [s]
string message           # human-readable reason for the state
