# Coupling message, actuator -> surface (/ha/interface_map, /eha/interface_map).
# Over the step [t0, t0 + step], at the node instants t_j = t0 + j*step/nodes, j = 0..nodes, the force the
# actuator exerts on the surface (through its transmission stiffness) is an affine function of the
# still unknown surface positions and of the actuator command held over the step:
#   F[0] = force_start
#   F[j] = offset[j-1] + sum_i surface_gain[j-1, i-1] * x_d[i] + command_gain[j-1] * u,   j, i = 1..nodes
# where x_d[i] is the surface position at t_i (x_d linear in between; x_d[0] is the known start value).
# Exact for the actuator's own linear model with that input. The surface solves the coupled interface
# from both maps and its own model and answers with InterfaceTrajectory.
# The same holds for the actuator's outputs at the end of the step (the ActuatorState fields force, position,
# velocity, load_pressure, command, motor_speed, motor_current, in that order: K = 7 values):
#   y = output_offset + sum_i output_surface_gain[:, i-1] * x_d[i] + output_command_gain * u
# surface_plant evaluates it as soon as it has solved the step and publishes /ha/state or /eha/state at
# t0 + step itself, so the controller does not wait for the actuator to advance (two message hops per step).

std_msgs/Header header   # stamp: t0, start of the step [s]; frame_id: "ha" or "eha"
uint64 seq               # +1 per step
uint64 run_id            # id of the run this message belongs to (random, new at every /sim/start, drawn by
                         # surface_plant); nodes reject messages of another run (docs/interface.md: run integrity)
float64 step             # step length [s]
uint32 nodes             # number of nodes M after t0
float64 force_start      # F at t0 [N]
float64[] offset         # M values [N]
float64[] surface_gain   # M x M, row-major, lower triangular [N/m] (in every map: each map stands alone)
float64[] command_gain   # M values [N/A] (HA) or [N/V] (EHA)
uint8 mode               # ActuatorState.MODE_* of the actuator over this step
float64[] output_start   # the K outputs at t0 (surface_plant publishes them as the state of a run's first step)
float64[] output_offset  # K values
float64[] output_surface_gain  # K x M, row-major
float64[] output_command_gain  # K values (the command row is 1, or 0 with a jammed valve: the held current
                               # is in output_offset)
float64[] state          # the actuator's model state at t0 (x [m], v [m/s], P [Pa], then its own states):
                         # lets the surface take over with a damping model if this actuator's node is lost
