# Controller diagnostics, published by each controller on /machine_NN/controller_status
# (at its own rate, for logging; never read by other controllers).

std_msgs/Header header     # stamp = simulation time of the last measurement processed
uint16 machine_index
string controller_kind
uint64 last_step
uint32 rejected_inputs
float64[] estimates        # adaptive estimates (AEC: theta_hat_1..5); empty for other kinds
float64 e_q_tilde          # E'_q - E'_q0 used in the last update, pu
float64 lyapunov_w         # controller-local part of W that it can evaluate (diagnostic), or NaN
