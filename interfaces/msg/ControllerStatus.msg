# Status of sync_controller on /controller/status: at every change (rejected demands: at most every 0.1 s)
# and about once per wall-clock second.

uint8 FCC_INTERNAL=0     # demand from the built-in scenario profile
uint8 FCC_WAITING=1      # demand source is the FCC topic, no valid demand received yet (demand 0 held)
uint8 FCC_OK=2           # valid demands arriving within the deadline
uint8 FCC_HOLD=3         # FCC silent past demand.timeout (or a demand.lockstep step went on without it): last valid demand held
uint8 FCC_SAFE=4         # FCC silent past demand.safe_timeout: demand ramps to demand.safe_position at demand.safe_rate

std_msgs/Header header   # stamp: simulation time [s]
string controller        # "pid", "integrated_fuzzy" or "robust"
string mode              # "active_active", "ha_active" (EHA passive) or "eha_active" (HA passive)
float64 mode_since       # simulation time the mode was entered [s]
string mode_reason       # why: "start", "operator", or the watchdog's finding
uint8 fcc                # one of FCC_*
float64 demand           # demand in use X_r, after the rate limits [m]
uint64 demands_accepted  # valid demands received on /fcc/demand in this run
uint64 demands_rejected  # rejected demands (NaN, beyond stroke, stamp, seq, another source, ...) in this run
string last_rejection    # reason of the last rejection, naming the limit
bool ha_alive            # HA state samples fresh by the sim-time watchdog (watchdog.periods), not lost
bool eha_alive           # EHA state samples fresh by the sim-time watchdog (watchdog.periods), not lost
string fcc_source        # Demand.source of the FCC in control ("" before the first accepted demand)
uint64 fcc_seq           # seq of the last demand accepted from it
float64 fcc_demand       # its last accepted demand, the target the demand in use ramps to [m]
uint64 demands_lost      # demands never received: gaps in seq, counted from each source's first received demand
string rejected_source   # last source rejected because another FCC is in control ("" if none)
uint64 lockstep_misses   # demand.lockstep: control steps that went on without the FCC's demand (HOLD)
uint64 ha_deadline_misses    # times in this run /ha/state missed its DDS deadline (wall clock): diagnostics (the lock-step waited), never ha_alive
uint64 eha_deadline_misses   # times in this run /eha/state missed its DDS deadline (wall clock): diagnostics, never eha_alive
