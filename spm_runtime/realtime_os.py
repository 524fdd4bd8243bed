"""What a realtime run asks of the operating system for the simulator's loop (no ROS import):
a realtime scheduling priority, pinning to CPUs, memory locked. Each is asked for only when
the run's options say so, each falls back with a warning where it is not permitted (an
unprivileged user, a container without CAP_SYS_NICE / CAP_SYS_RESOURCE), and each is measured
in docs/performance.md ("Realtime").

Why a priority: under Linux's default scheduler a busy machine takes the loop's CPU at its
tick. ``nice`` on the other jobs does not help where the kernel groups processes by session
(autogroup, /proc/sys/kernel/sched_autogroup_enabled = 1: each terminal's jobs share one
fair slice whatever their nice value); SCHED_FIFO runs the loop before any of them.

The priority and the pinning are set on the calling thread only (Linux applies both per
thread): the loop's thread, after the middleware's threads exist, so those stay as they were.

Why a GIL switch interval: a Python thread that wants the interpreter waits for the holder to
release it, and asks it to only after the switch interval (5 ms by default,
sys.getswitchinterval); the loop's thread, woken at its tick while another thread of the
process (the middleware's callbacks, the recording's status listener) holds the interpreter,
can lose that long, preempted or not. A shorter interval bounds the wait.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import math
import os
import resource
import sys
from dataclasses import dataclass

_LOG = logging.getLogger(__name__)

MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h>
# realtime mode's default priority for the loop thread (lockstep: none), as ros2_control's
# controller manager asks 50 for its loop by default; above the kernel's default threaded
# interrupt handlers' 50 it would delay them. Measured: docs/performance.md, "Realtime"
REALTIME_PRIORITY = 50
# realtime mode's default GIL switch interval (lockstep: Python's 5 ms), measured in
# docs/performance.md, "Realtime"
REALTIME_GIL_INTERVAL_S = 5e-4


@dataclass(frozen=True)
class RealtimeOptions:
    """rt_priority: SCHED_FIFO priority 1-99 (0: the default scheduler); cpus: the CPUs the
    loop's thread may run on (empty: any); lock_memory: mlockall(MCL_CURRENT | MCL_FUTURE)."""

    rt_priority: int = 0
    cpus: tuple[int, ...] = ()
    lock_memory: bool = False
    gil_interval_s: float = 0.0  # sys.setswitchinterval for the process; 0: Python's own

    def __post_init__(self) -> None:
        if not 0 <= self.rt_priority <= 99:
            raise ValueError(f"rt_priority must be 0 (off) or 1-99, got {self.rt_priority}")
        n_cpus = os.cpu_count() or 1
        bad = [c for c in self.cpus if not 0 <= c < n_cpus]
        if bad:
            raise ValueError(f"cpus {bad} not on this machine (CPUs 0-{n_cpus - 1})")
        if not (math.isfinite(self.gil_interval_s) and self.gil_interval_s >= 0):
            raise ValueError(f"gil_interval_s must be >= 0, got {self.gil_interval_s}")

    @classmethod
    def parse_cpus(cls, text: str) -> tuple[int, ...]:
        """'1' or '0,1' (a parameter's text) -> (1,) / (0, 1); '' -> ()."""
        try:
            return tuple(sorted({int(c) for c in text.split(",") if c.strip()}))
        except ValueError:
            raise ValueError(f"cpus must be CPU numbers separated by commas, got {text!r}"
                             ) from None

    @property
    def any(self) -> bool:
        return bool(self.rt_priority or self.cpus or self.lock_memory or self.gil_interval_s)


def apply(options: RealtimeOptions) -> list[str]:
    """Ask for each option; what was granted, as text (each refusal logged as a warning)."""
    granted: list[str] = []
    if options.gil_interval_s:
        sys.setswitchinterval(options.gil_interval_s)
        granted.append(f"GIL switch interval {options.gil_interval_s * 1e3:g} ms")
    if options.rt_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(options.rt_priority))
            granted.append(f"SCHED_FIFO priority {options.rt_priority}")
        except OSError as exc:
            _LOG.warning("realtime priority refused (%s): the loop keeps the default "
                         "scheduler", exc.strerror)
    if options.cpus:
        try:
            os.sched_setaffinity(0, options.cpus)
            granted.append(f"pinned to CPUs {','.join(map(str, options.cpus))}")
        except OSError as exc:
            _LOG.warning("pinning refused (%s)", exc.strerror)
    if options.lock_memory:
        problem = _lock_memory()
        if problem:
            _LOG.warning("memory not locked (%s)", problem)
        else:
            granted.append("memory locked")
    return granted


def _lock_memory() -> str:
    """mlockall after lifting RLIMIT_MEMLOCK where permitted; '' or what went wrong."""
    # an unprivileged process keeps its limit; mlockall may still fit in it
    with contextlib.suppress(OSError, ValueError):
        resource.setrlimit(resource.RLIMIT_MEMLOCK,
                           (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        return os.strerror(ctypes.get_errno())
    return ""
