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
float64 lag              # realtime pacing: how far simulation time lags wall time [s]
string message           # human-readable reason for the state
