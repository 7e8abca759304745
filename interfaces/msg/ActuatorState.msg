# State of one actuator (HA or EHA) at the end of a simulation step.
# Published by surface_plant on /ha/state and /eha/state, evaluated from the actuator's output map
# (InterfaceMap) as soon as the step is solved; by its stand-in model (mode FAILED) for a lost actuator.

uint8 MODE_ACTIVE=0      # actuator follows its command
uint8 MODE_DAMPING=1     # cylinder bypassed: acts as a viscous damper (passive)
uint8 MODE_FAILED=2      # actuator lost (no model running)

std_msgs/Header header   # stamp: simulation time of this state [s]; frame_id: "ha" or "eha"
uint64 seq               # +1 per published state, starts at 0; a gap means a lost message
uint64 run_id            # id of the run this message belongs to (random, new at every /sim/start, drawn by
                         # surface_plant); nodes reject messages of another run (docs/interface.md: run integrity)
uint8 mode               # one of MODE_*
float64 position         # rod position x_h / x_e [m], positive extends towards the surface
float64 velocity         # rod velocity [m/s]
float64 load_pressure    # cylinder load pressure P_h / P_e [Pa]
float64 force            # output force on the surface F = K (x - x_d) [N]
float64 command          # command applied over the step that ended here: HA servo current [A] or EHA motor voltage [V]
float64 motor_speed      # EHA motor angular velocity omega_e [rad/s]; 0 for the HA
float64 motor_current    # EHA armature current i_e [A]; 0 for the HA
