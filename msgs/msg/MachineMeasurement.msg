# Local measurements of one machine at one lockstep sample.
# Published by the grid simulator only, on /machine_NN/measurement (NN = machine_index, 2 digits).
# Per-unit quantities are on the system base (100 MVA for case118); angles in rad.
# This is everything a decentralized (local-information) controller may use.

std_msgs/Header header   # stamp = simulation time t_k; frame_id = "machine_NN"
uint16 machine_index     # 1-based machine index j (1..m), order of the case's generator table
uint32 bus               # case bus number of the machine's terminal bus
uint64 step              # lockstep sample index k (0 = first sample of the run)
uint8[16] run_id         # the run it belongs to: a controller ignores another run's samples

float64 v_t              # terminal voltage magnitude V_t, pu
float64 delta_rel        # relative rotor angle delta~ = delta - theta_bus, rad
float64 omega            # rotor speed deviation omega = w - w_s, rad/s
float64 p_e              # electrical active power P_e, pu (system base)
float64 q_e              # electrical reactive power Q_e, pu (system base)
float64 e_q_prime        # q-axis transient voltage E'_q, pu (plant's value: ideal estimator)
float64 e_fd             # field voltage E_fd, pu

# Authentication (spm_runtime/auth.py, docs/security.md): HMAC-SHA256 with the machine's key of
# the run over (machine_index, bus, step, stamp, the seven quantities above, run_id). A
# controller answers only a sample with a valid tag (the operating point's alike).
uint8[32] auth_tag
