# What sync_controller computed for one control step, on /controller/state.

std_msgs/Header header          # stamp: t_k [s]
uint64 seq                      # +1 per control step
uint64 run_id                   # run id of the samples this step was computed from (see ActuatorState)
string controller               # "pid", "integrated_fuzzy" or "robust"
string mode                     # "active_active", "ha_active", "eha_active"
float64 demand                  # demand X_r in use [m]
float64 reference_position      # trajectory X_tr [m]
float64 reference_velocity      # dX_tr [m/s]
float64 reference_acceleration  # ddX_tr [m/s^2]
float64 ha_feedforward          # I_s1 [A]
float64 ha_feedback             # I_s2 (FPTC or PID) [A]
float64 ha_force_fighting       # I_s3 (FFTC) [A]
float64 eha_feedforward         # U_e1 [V]
float64 eha_feedback            # U_e2 [V]
float64 eha_force_fighting      # U_e3 [V]
bool ha_saturated               # HA current hit its limit this step
bool eha_saturated              # EHA voltage hit its limit this step
