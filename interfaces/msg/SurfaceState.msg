# State of the control surface at the end of a simulation step, published by surface_plant on /surface/state.

std_msgs/Header header   # stamp: simulation time of this state [s]
uint64 seq               # +1 per published state, starts at 0
uint64 run_id            # id of the run this message belongs to (random, new at every /sim/start, drawn by
                         # surface_plant); nodes reject messages of another run (docs/interface.md: run integrity)
float64 position         # linear surface displacement x_d = r_d * theta_d [m]
float64 velocity         # [m/s]
float64 acceleration     # [m/s^2]
float64 load             # equivalent air load F_L acting over the step that ended here [N], opposes positive x_d
float64 ha_force         # F_h = K (x_h - x_d) at this instant [N]
float64 eha_force        # F_e = K (x_e - x_d) at this instant [N]
float64 force_fighting   # e_f = F_h - F_e [N]
