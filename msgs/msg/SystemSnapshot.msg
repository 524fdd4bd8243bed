# Whole-system state at one sample, for logging and analysis. Published by the simulator only,
# on /grid/snapshot. Not for controllers: they use their own machine's MachineMeasurement.
# Per-unit on the system base; angles in rad; arrays in case order.

std_msgs/Header header     # stamp = simulation time t_k
uint8[16] run_id           # the run it belongs to: readers ignore, and count, another run's
uint64 step                # lockstep sample index k

uint32[] bus_numbers       # case bus numbers, length b
float64[] bus_v            # bus voltage magnitudes V, pu, length b
float64[] bus_theta        # bus voltage angles theta, rad, length b

uint32[] machine_buses     # terminal bus of each machine, length m
float64[] delta            # rotor angles delta, rad (same reference as bus_theta)
float64[] omega            # speed deviations omega, rad/s
float64[] p_e              # electrical active power, pu
float64[] q_e              # electrical reactive power, pu
float64[] e_q_prime        # E'_q, pu
float64[] e_d_prime        # E'_d, pu
float64[] e_fd             # field voltage E_fd, pu
float64[] u                # supplementary input applied during the coming step, pu

string active_event        # description of the event(s) in force, "" when none
