# Simulator run status. Published on /grid/status at each step and at every state change.

uint8 STATE_WAITING = 0    # waiting for controllers (handshake)
uint8 STATE_RUNNING = 1
uint8 STATE_DONE = 2       # horizon reached
uint8 STATE_DIVERGED = 3   # numerical divergence or loss of synchronism; see message
uint8 STATE_ERROR = 4

std_msgs/Header header     # stamp = simulation time
uint8[16] run_id           # the run it belongs to: readers ignore, and count, another run's
uint8 state                # STATE_* above
uint64 step                # last completed lockstep index
uint16 machines_total
uint16 machines_ready      # controllers that answered the handshake
uint64 missed_deadlines    # total commands that missed their deadline so far
uint16[] missed_now        # machine indices (1-based) that missed this step's deadline
uint16[] rejected_now      # machine indices whose command was refused this step (wrong index, NaN)
uint64 intrusions          # commands refused so far as not genuine: bad tag, another run, replay
uint16[] intruded_now      # machine indices whose topic carried such a command this step
uint64 clamped             # commands clamped to the plant's input limit so far
uint16[] clamped_now       # machine indices whose command was clamped this step
float64 step_wall_ms       # wall time of the last step, ms
float64 real_time_factor   # simulated seconds per wall second since the start of the run
# realtime mode (lockstep: zeros): how far behind its tick (wall start + k periods) a step started
uint64 overruns            # steps that started a whole period or more late, so far
float64 max_lag_ms         # the largest lag so far
float64 lag_p50_ms         # the lags' median, p99 and p99.9 over the run: in its last status
float64 lag_p99_ms         # (done, diverged, error); NaN before
float64 lag_p999_ms
string message
