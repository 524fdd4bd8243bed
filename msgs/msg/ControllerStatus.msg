# Controller diagnostics, published by each controller on /machine_NN/controller_status
# (at its own rate, for logging; never read by other controllers).

std_msgs/Header header     # stamp = simulation time of the last measurement processed
uint8[16] run_id           # the run it belongs to: readers ignore, and count, another run's
uint16 machine_index
string controller_kind
uint64 last_step
uint32 rejected_inputs
uint32 intrusions          # samples refused as not genuine: another run's id, invalid tag, replay
float64[] estimates        # adaptive estimates (AEC: theta_hat_1..5); empty for other kinds
float64 e_q_tilde          # E'_q - E'_q0 used in the last update, pu
float64 lyapunov_w         # controller-local part of W that it can evaluate (diagnostic), or NaN

# The E'_q source (estimator.kind: plant | algebraic | ekf) and, for the EKF, its state
# (aec_node/ekf.py). While ESTIMATOR_DIVERGED the controller holds or zeroes u
# (ExcitationCommand STATUS_HELD / STATUS_ZERO).
uint8 ESTIMATOR_NONE = 0         # a source without a filter (plant, algebraic)
uint8 ESTIMATOR_TRACKING = 1
uint8 ESTIMATOR_PREDICTING = 2   # no measurement update (V_t too low): the model alone
uint8 ESTIMATOR_OUTLIER = 3      # the last sample was rejected by the innovation gate
uint8 ESTIMATOR_RESET = 4        # covariance reset after persistent rejections
uint8 ESTIMATOR_DIVERGED = 5     # estimate not used: u held or zeroed
string estimator_kind
uint8 estimator_state
float64 e_q_prime_estimate     # the source's E'_q, pu (NaN if none yet)
float64 e_q_prime_std          # its standard deviation (EKF), NaN otherwise
uint32 estimator_outliers      # samples rejected by the EKF's gate so far
uint32 estimator_resets        # EKF covariance resets so far
