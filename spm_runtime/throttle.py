"""Throttled log lines that cost nothing while throttled (the one place for them).

rclpy's logger works out its caller's file and line (inspect.getframeinfo, os.path.realpath:
calls to the file system) on every call, before it looks at ``throttle_duration_sec``:
measured here about 750 µs of CPU per throttled call (rclpy 9.1, Kilted). On a path that runs
per message (a sample of another run, a refused command), the warning then cost far more than
the message, and two runs forced onto one domain stalled each other's lockstep for whole
deadlines. A :class:`Throttle` decides first and calls the logger only for a line it writes.
One per call site, as rclpy throttles per call site.
"""

from __future__ import annotations

import math
import time
from typing import Any


class Throttle:
    """At most one line per ``period_s`` through ``logger`` (an rclpy logger)."""

    def __init__(self, logger: Any, period_s: float) -> None:
        self._logger = logger
        self.period_s = period_s
        self._next = -math.inf

    def _due(self) -> bool:
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + self.period_s
        return True

    def warning(self, text: str) -> None:
        if self._due():
            self._logger.warning(text)

    def info(self, text: str) -> None:
        if self._due():
            self._logger.info(text)
