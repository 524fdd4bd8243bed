"""A per-step trace of a simulator run: when each step was due and started, how long its phases
took, what the solver, the garbage collector, the recording and the scheduler did in it.

Realtime mode's question is why a step started late (spm_runtime.lockstep.Pacing counts the
lags); the trace answers it step by step. It is written as a CSV file at the end of the run
(``trace`` parameter of the simulator node, ``--trace FILE`` of the launcher) and read by
``scripts/realtime_trace.py``. No ROS import: the simulator node marks the phases.

Each row is one step k (times in ms; ``due`` and ``start`` from the run's wall-clock start):

    step, due, start, lag           the tick (k periods after the start; lockstep: = start),
                                    when the step began (after the wait for its tick), lag
    flush                           the recording's batched write in the wait before the step
    publish, collect, report,       the phases' durations: the samples sent; the commands
    advance, status                 collected (composed: the controllers' work is in it); the
                                    step's snapshot and reports; the DAE to t_k+1 (events
                                    included); the status published
    cpu                             the simulator thread's CPU time over the step (wall less
                                    cpu = time the thread waited or was preempted)
    gc, gc_gen                      time in Python's cyclic garbage collector during the step
                                    and its wait, and the oldest generation collected (-1 none)
    iterations, factorizations      Newton iterations and LU factorizations of the step
    preempted                       involuntary context switches of the thread in the step

A row costs about 120 bytes held in memory (an hour at 100 Hz: 43 MB); the trace is off
unless asked for.
"""

from __future__ import annotations

import gc
import resource
import time
from array import array
from pathlib import Path

import numpy as np

PHASES = ("publish", "collect", "report", "advance", "status")
COLUMNS = ("step", "due", "start", "lag", "flush", *PHASES, "cpu", "gc", "gc_gen",
           "iterations", "factorizations", "preempted")


def _involuntary_switches() -> int:
    return resource.getrusage(resource.RUSAGE_THREAD).ru_nivcsw


class StepTrace:
    """Rows of COLUMNS, one per step (module docstring). Call ``begin`` when the step starts
    (after its wait), ``phase`` at the end of each of PHASES in order, ``end`` with the
    solver's totals; ``flushed`` around the recording's write; ``write`` at the end."""

    def __init__(self, path: Path, wall_start: float) -> None:
        self.path = Path(path)
        self.wall_start = wall_start
        self.columns = {name: array("d") for name in COLUMNS}
        self._row: dict[str, float] = {}
        self._mark = self._cpu0 = 0.0
        self._switches0 = 0
        self._gc_ms = 0.0
        self._gc_gen = -1
        self._gc_began = 0.0
        self._flush_ms = 0.0
        self._solver0 = (0, 0)
        gc.callbacks.append(self._on_gc)

    def restart(self, wall_start: float) -> None:
        """The clock starts (after the handshake): rows from now on."""
        self.wall_start = wall_start
        self._gc_ms, self._gc_gen, self._flush_ms = 0.0, -1, 0.0

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._gc_began = time.perf_counter()
        else:
            self._gc_ms += (time.perf_counter() - self._gc_began) * 1e3
            self._gc_gen = max(self._gc_gen, int(info.get("generation", -1)))

    def flushed(self, seconds: float) -> None:
        self._flush_ms += seconds * 1e3

    def begin(self, step: int, due: float, solver_totals: tuple[int, int]) -> None:
        now = time.monotonic()
        self._row = {"step": step, "due": (due - self.wall_start) * 1e3,
                     "start": (now - self.wall_start) * 1e3,
                     "lag": max(0.0, now - due) * 1e3, "flush": self._flush_ms}
        self._mark = time.perf_counter()
        self._cpu0 = time.thread_time()
        self._switches0 = _involuntary_switches()
        self._solver0 = solver_totals
        self._flush_ms = 0.0

    def phase(self, name: str) -> None:
        now = time.perf_counter()
        self._row[name] = (now - self._mark) * 1e3
        self._mark = now

    def end(self, solver_totals: tuple[int, int]) -> None:
        row = self._row
        row["cpu"] = (time.thread_time() - self._cpu0) * 1e3
        row["gc"], row["gc_gen"] = self._gc_ms, self._gc_gen
        row["iterations"] = solver_totals[0] - self._solver0[0]
        row["factorizations"] = solver_totals[1] - self._solver0[1]
        row["preempted"] = _involuntary_switches() - self._switches0
        for name in COLUMNS:  # a phase the step did not reach (the last step) is 0
            self.columns[name].append(row.get(name, 0.0))
        self._gc_ms, self._gc_gen = 0.0, -1

    def write(self) -> Path:
        """The CSV file (header COLUMNS); the gc callback removed."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rows = zip(*(self.columns[name] for name in COLUMNS), strict=True)
        with self.path.open("w") as f:
            f.write(",".join(COLUMNS) + "\n")
            for row in rows:
                f.write(",".join(f"{v:.6g}" for v in row) + "\n")
        return self.path


def read_trace(path: Path | str) -> dict[str, np.ndarray]:
    """The columns of a trace file, by name (scripts/realtime_trace.py)."""
    data = np.genfromtxt(path, delimiter=",", names=True, ndmin=1)
    missing = [c for c in COLUMNS if c not in data.dtype.names]
    if missing:
        raise ValueError(f"{path}: not a step trace (no column {', '.join(missing)})")
    return {name: np.asarray(data[name], dtype=float) for name in COLUMNS}
