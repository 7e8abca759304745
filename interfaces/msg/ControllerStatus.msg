# Status of sync_controller on /controller/status: at every change and about once per wall-clock second.

uint8 FCC_INTERNAL=0     # demand from the built-in scenario profile
uint8 FCC_WAITING=1      # demand source is the FCC topic, no valid demand received yet (demand 0 held)
uint8 FCC_OK=2           # valid demands arriving within the deadline
uint8 FCC_HOLD=3         # FCC silent past demand.timeout: last valid demand held
uint8 FCC_SAFE=4         # FCC silent past demand.safe_timeout: demand moved to demand.safe_position

std_msgs/Header header   # stamp: simulation time [s]
string controller        # "pid", "integrated_fuzzy" or "robust"
string mode              # "active_active", "ha_active" (EHA passive) or "eha_active" (HA passive)
float64 mode_since       # simulation time the mode was entered [s]
string mode_reason       # why: "start", "operator", or the watchdog's finding
uint8 fcc                # one of FCC_*
float64 demand           # demand in use X_r [m]
uint64 demands_accepted  # valid demands received on /fcc/demand
uint64 demands_rejected  # rejected demands (NaN, beyond stroke, beyond rate, ...)
string last_rejection    # reason of the last rejection, naming the limit
bool ha_alive            # HA state samples arriving within the watchdog bound
bool eha_alive           # EHA state samples arriving within the watchdog bound
