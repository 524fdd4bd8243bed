"""Realtime mode's plain parts (no ROS): the step trace, the lag fields of the simulator's
status and the run's max-lag check, the operating-system options, and the trace reader's
account of a late step. The runs themselves: test_runtime (a paced run, one that falls
behind)."""

from __future__ import annotations

import gc
import math
import os
import sys
import threading
import time

import numpy as np
import pytest
from conftest import load_script

from spm_runtime.lockstep import LAG_PERCENTILES, Pacing, lag_field
from spm_runtime.realtime_os import RealtimeOptions, apply
from spm_runtime.step_trace import COLUMNS, PHASES, StepTrace, read_trace


def traced_steps(path, n: int, collect_in: int = -1) -> StepTrace:
    """A trace of n steps whose ticks are 10 ms apart, 4 Newton iterations each and one
    factorization in step 1; step `collect_in` runs a full garbage collection in its
    'advance' phase."""
    trace = StepTrace(path, wall_start=time.monotonic())
    for k in range(n):
        trace.begin(k, trace.wall_start + 0.01 * k, (10 * k, k))
        for name in PHASES:
            if name == "advance" and k == collect_in:
                gc.collect()
            trace.phase(name)
        trace.end((10 * k + 4, k + (k == 1)))
    return trace


def test_step_trace_rows_round_trip_with_the_collector_and_the_solver(tmp_path):
    trace = traced_steps(tmp_path / "t.csv", 3, collect_in=2)
    rows = read_trace(trace.write())
    assert list(rows) == list(COLUMNS)
    assert rows["step"].tolist() == [0, 1, 2]
    assert rows["iterations"].tolist() == [4, 4, 4]
    assert rows["factorizations"].tolist() == [0, 1, 0]
    assert rows["gc_gen"].tolist() == [-1, -1, 2] and rows["gc"][2] > 0
    assert np.all(rows["cpu"] >= 0) and np.all(rows["due"] == pytest.approx([0, 10, 20]))
    assert trace._on_gc not in gc.callbacks  # written: the collector no longer watched


def test_read_trace_refuses_another_csv(tmp_path):
    other = tmp_path / "other.csv"
    other.write_text("step,lag\n0,1\n")
    with pytest.raises(ValueError, match="not a step trace"):
        read_trace(other)


def test_status_fields_carry_the_percentiles_only_at_the_end():
    pacing = Pacing(0.01)
    for k in range(100):
        pacing.started(0.02 if k == 50 else 0.001)
    running, final = pacing.status_fields(final=False), pacing.status_fields(final=True)
    assert running["overruns"] == final["overruns"] == 1
    assert running["max_lag_ms"] == final["max_lag_ms"] == pytest.approx(20.0)
    fields = [lag_field(name) for name in LAG_PERCENTILES]
    assert fields == ["lag_p50_ms", "lag_p99_ms", "lag_p999_ms"]
    assert all(math.isnan(running[f]) for f in fields)
    assert final["lag_p50_ms"] == pytest.approx(1.0)
    assert final["lag_p999_ms"] == pytest.approx(np.percentile([1.0] * 99 + [20.0], 99.9))


def test_max_lag_is_exceeded_by_the_last_step_only():
    pacing = Pacing(0.01)
    assert not pacing.exceeds(0.005)  # no step yet
    pacing.started(0.006)
    assert pacing.exceeds(0.005) and not pacing.exceeds(0.0) and not pacing.exceeds(0.01)
    pacing.started(0.001)  # a late step before does not end the run later
    assert not pacing.exceeds(0.005)


def test_realtime_options_are_checked():
    with pytest.raises(ValueError, match="rt_priority"):
        RealtimeOptions(rt_priority=100)
    with pytest.raises(ValueError, match="not on this machine"):
        RealtimeOptions(cpus=(os.cpu_count() or 1,))
    with pytest.raises(ValueError, match="CPU numbers"):
        RealtimeOptions.parse_cpus("one")
    with pytest.raises(ValueError, match="gil_interval_s"):
        RealtimeOptions(gil_interval_s=-1.0)
    assert RealtimeOptions.parse_cpus(" 1,0,1 ") == (0, 1)
    assert not RealtimeOptions().any and RealtimeOptions(lock_memory=True).any


def test_the_gil_interval_is_the_processs():
    before = sys.getswitchinterval()
    try:
        assert apply(RealtimeOptions(gil_interval_s=0.0005)) == ["GIL switch interval 0.5 ms"]
        assert sys.getswitchinterval() == pytest.approx(0.0005)
    finally:
        sys.setswitchinterval(before)


def test_pinning_applies_to_the_calling_thread_only():
    """The loop's thread is pinned; the process's other threads keep their CPUs."""
    before = os.sched_getaffinity(0)
    seen: dict[str, object] = {}

    def loop_thread() -> None:
        seen["granted"] = apply(RealtimeOptions(cpus=(min(before),)))
        seen["cpus"] = os.sched_getaffinity(0)

    worker = threading.Thread(target=loop_thread)
    worker.start()
    worker.join()
    assert seen["granted"] == [f"pinned to CPUs {min(before)}"]
    assert seen["cpus"] == {min(before)}
    assert os.sched_getaffinity(0) == before


def test_the_trace_reader_names_why_a_step_started_late(tmp_path):
    """scripts/realtime_trace.py's account: the step before ran past the tick, or the
    recording's write in the slack did, or neither (a late wake-up)."""
    script = load_script("realtime_trace")
    period = 10.0
    rows = {name: np.zeros(4) for name in COLUMNS}
    rows["due"] = np.array([0.0, 10.0, 20.0, 30.0])
    rows["start"] = np.array([0.0, 12.0, 21.0, 30.5])
    for name in PHASES:
        rows[name] = np.array([2.4, 1.0, 1.0, 1.0])  # step 0: 12 ms of work
    rows["flush"] = np.array([0.0, 0.0, 5.0, 0.0])  # before step 2: 5 ms of writing
    assert "the step before ran 12.00 ms" in script.cause(rows, 1, period)
    assert "the recording's write took 5.00 ms" in script.cause(rows, 2, period)
    assert script.cause(rows, 3, period) == "the wake-up was late"
