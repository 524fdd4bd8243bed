"""Test-only controller kinds: a small speed feedback whose law fails every FAIL_EVERY-th
sample (raises, returns NaN, returns nothing), and a kind that breaks the protocol."""

from __future__ import annotations

import math
from dataclasses import dataclass

from aec_node.base import ControllerKind

FAIL_EVERY = 5


@dataclass(frozen=True)
class FaultySettings:
    gain: float = 0.05
    u_max: float = 0.1


class _Faulty(ControllerKind):
    settings_schema = FaultySettings

    def control(self, m, est):
        if m.step % FAIL_EVERY == FAIL_EVERY - 1:
            return self.fail()
        return self.section.gain * (m.v_t - self.equilibrium.v_t) + 1e-3 * (m.step % 3)

    def fail(self):
        raise NotImplementedError


class Raises(_Faulty):
    kind = "raises"

    def fail(self):
        raise ZeroDivisionError("the law divided by zero")


class ReturnsNan(_Faulty):
    kind = "nan"

    def fail(self):
        return math.nan


class ReturnsNothing(_Faulty):
    kind = "nothing"

    def fail(self):
        return None


class NoSchema(ControllerKind):
    kind = "broken"

    def control(self, m, est):
        return 0.0
