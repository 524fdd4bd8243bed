"""The launcher's watch of processes it did not start itself (spm_runtime.processes.
ForkedProcess: the zygote's children), with real processes: alive, terminated but not reaped
(a zombie, as the zygote's children are until it reaps them), gone; through a pidfd and
through the /proc entry where there is none."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest

from spm_runtime.processes import ForkedProcess


def terminated_within(proc: ForkedProcess, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return True
        time.sleep(0.01)
    return False


@pytest.mark.parametrize("watch", ["pidfd", "proc"])
def test_a_watched_process_is_running_until_it_terminates_reaped_or_not(watch):
    child = subprocess.Popen(["sleep", "30"])
    try:
        proc = ForkedProcess(child.pid)
        if watch == "proc":
            proc._pidfd = None  # as on a system without pidfd_open
        assert proc.poll() is None
        child.send_signal(signal.SIGKILL)
        # not reaped yet: a zombie, which has terminated all the same
        assert terminated_within(proc, 10.0)
        assert child.poll() is not None  # reaped now; the watch stays terminated
        assert proc.poll() == -1
        assert proc.wait(timeout=1.0) == -1
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


def test_a_process_already_gone_is_terminated():
    child = subprocess.Popen(["true"])
    child.wait()
    assert ForkedProcess(child.pid).poll() == -1
