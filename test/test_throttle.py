"""spm_runtime.throttle: at most one line per period, and the logger not called in between
(rclpy's logger costs about 750 µs per call even when it throttles)."""

from __future__ import annotations

import time

from spm_runtime.throttle import Throttle


class Lines:
    """A logger's interface, writing into a list."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warning(self, text: str) -> None:
        self.lines.append(("warning", text))

    def info(self, text: str) -> None:
        self.lines.append(("info", text))


def test_one_line_per_period_and_the_logger_untouched_in_between():
    lines = Lines()
    said = Throttle(lines, 0.2)
    for k in range(100):
        said.warning(f"w{k}")
    assert lines.lines == [("warning", "w0")]
    time.sleep(0.25)
    said.info("later")
    said.info("too soon")
    assert lines.lines == [("warning", "w0"), ("info", "later")]


def test_each_throttle_is_its_own_call_site():
    lines = Lines()
    first, second = Throttle(lines, 10.0), Throttle(lines, 10.0)
    first.warning("a")
    second.warning("b")
    first.warning("c")
    assert [text for _, text in lines.lines] == ["a", "b"]
