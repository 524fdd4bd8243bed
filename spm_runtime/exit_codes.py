"""Exit codes of the simulator node and the launcher; a launched run exits with the simulator's
code, or EXIT_RECORDING when the run completed but its recording did not (one place for the
node, the launcher and the evaluation; no ROS import)."""

import signal

EXIT_OK, EXIT_CONFIG, EXIT_DIVERGED, EXIT_HANDSHAKE, EXIT_INTERRUPTED = 0, 2, 3, 4, 130
EXIT_RECORDING = 5  # launcher: the run completed, its MCAP file is incomplete (writer died)
EXIT_REALTIME_LOST = 6  # realtime with max_lag_s: the plant fell further behind the wall clock

OUTCOMES = {EXIT_OK: "completed", EXIT_CONFIG: "configuration error", EXIT_DIVERGED: "diverged",
            EXIT_HANDSHAKE: "handshake failed", EXIT_INTERRUPTED: "interrupted",
            EXIT_RECORDING: "recording incomplete",
            EXIT_REALTIME_LOST: "fell behind real time (max lag exceeded)"}


def outcome_text(code: int) -> str:
    """A run's outcome from the launcher's exit code (the launcher's summary, the batch's)."""
    if code in OUTCOMES:
        return OUTCOMES[code]
    if code > 128 and code - 128 in signal.valid_signals():
        return f"simulator killed by signal {code - 128} ({signal.Signals(code - 128).name})"
    return f"simulator exit code {code}"
