"""Sources of E'_q (and E'_d, I_d, I_q) from one machine's own measurement.

Axis convention of the paper (docs/paper-reading.md): V_d = -V_t sin δ̃, V_q = V_t cos δ̃
(Sauer-Pai's d-axis flipped, E'_d and I_d flip with it). With R_s = 0 the two-axis stator
equations in this convention are
    V_q = E'_q + x'_d I_d,    V_d = E'_d - x'_q I_q,
and P_e = V_d I_d + V_q I_q, Q_e = V_d I_q - V_q I_d. Substituting them gives eq. (1) of the
paper with the corrected coefficient (x'_d - x'_q)/(x'_d x'_q) of V_d V_q.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from spm_sim.measurement import LocalMeasurement

from .settings import EstimatorSettings


class TransientVoltages(NamedTuple):
    """What an E'_q source delivers for one sample (NaN = not available). A tuple: made
    54 times a step, and a frozen dataclass's __init__ sets each field through
    object.__setattr__ (about 4x the tuple's construction)."""

    e_q_prime: float
    e_d_prime: float
    i_d: float  # paper's d-axis (flipped), pu
    i_q: float


def dq_voltages(v_t: float, delta_rel: float) -> tuple[float, float]:
    """(V_d, V_q) in the paper's axes."""
    return -v_t * math.sin(delta_rel), v_t * math.cos(delta_rel)


def dq_currents(p_e: float, q_e: float, v_d: float, v_q: float) -> tuple[float, float]:
    """(I_d, I_q) from P_e = V_d I_d + V_q I_q, Q_e = V_d I_q - V_q I_d (det = V_t^2)."""
    v2 = v_d * v_d + v_q * v_q
    return (v_d * p_e - v_q * q_e) / v2, (v_q * p_e + v_d * q_e) / v2


def solve_transient_voltages(p_e: float, q_e: float, v_d: float, v_q: float, x_d_p: float,
                             x_q_p: float) -> tuple[float, float]:
    """(E'_d, E'_q) solving eq. (1)'s P_e and Q_e, linear in them, as a 2x2 system.

    P_e = a E'_d + b E'_q + c, Q_e = d E'_d + e E'_q + f with a = V_q/x'_q, b = -V_d/x'_d,
    c = -(x'_d - x'_q)/(x'_d x'_q) V_d V_q, d = V_d/x'_q, e = V_q/x'_d,
    f = -V_d^2/x'_q - V_q^2/x'_d; the determinant is V_t^2/(x'_d x'_q).
    """
    a, b = v_q / x_q_p, -v_d / x_d_p
    c = -(x_d_p - x_q_p) / (x_d_p * x_q_p) * v_d * v_q
    d, e = v_d / x_q_p, v_q / x_d_p
    f = -v_d * v_d / x_q_p - v_q * v_q / x_d_p
    det = a * e - b * d
    rp, rq = p_e - c, q_e - f
    return (e * rp - b * rq) / det, (a * rq - d * rp) / det


class EqPrimeSource:
    """Turns a (validated) measurement into E'_q, E'_d, I_d, I_q; None = cannot this sample.

    The hooks a filter needs have do-nothing defaults here, so the controllers call them on
    every source: input_applied(u) (the u the controller answered with), state
    (ControllerStatus.ESTIMATOR_*, 0 without a filter), unavailable_reason (why the last
    estimate was None), diagnostics()."""

    name = "source"
    state = 0
    unavailable_reason: str | None = None

    def estimate(self, m: LocalMeasurement) -> TransientVoltages | None:
        raise NotImplementedError

    def input_applied(self, u: float) -> None:
        """The input the controller applied after this sample (a filter's model input)."""

    def diagnostics(self) -> dict[str, Any]:
        return {"kind": self.name}


class MeasuredEqPrime(EqPrimeSource):
    """The plant's E'_q from the measurement (the ideal estimator of the paper's point (ii))."""

    name = "plant"

    def __init__(self, settings: EstimatorSettings, x_d_p: float, x_q_p: float) -> None:
        self._v_t_min = settings.v_t_min
        self._x_q_p = x_q_p

    def estimate(self, m: LocalMeasurement) -> TransientVoltages | None:
        v_d, v_q = dq_voltages(m.v_t, m.delta_rel)
        if m.v_t <= self._v_t_min:
            return TransientVoltages(m.e_q_prime, math.nan, math.nan, math.nan)
        i_d, i_q = dq_currents(m.p_e, m.q_e, v_d, v_q)
        e_d = v_d + self._x_q_p * i_q if math.isfinite(self._x_q_p) else math.nan
        return TransientVoltages(m.e_q_prime, e_d, i_d, i_q)


class AlgebraicEqPrime(EqPrimeSource):
    """E'_d, E'_q solved from the machine's own P_e, Q_e, V_t, δ̃ and nominal x'_d, x'_q."""

    name = "algebraic"

    def __init__(self, settings: EstimatorSettings, x_d_p: float, x_q_p: float) -> None:
        if not (x_d_p > 0.0 and x_q_p > 0.0):
            raise ValueError("algebraic E'_q source needs x_d_p > 0 and x_q_p > 0")
        self._v_t_min = settings.v_t_min
        self._x_d_p, self._x_q_p = x_d_p, x_q_p

    def estimate(self, m: LocalMeasurement) -> TransientVoltages | None:
        if m.v_t <= self._v_t_min:
            return None  # (P, Q)/V_t undefined: the caller rejects the sample
        v_d, v_q = dq_voltages(m.v_t, m.delta_rel)
        e_d, e_q = solve_transient_voltages(m.p_e, m.q_e, v_d, v_q, self._x_d_p, self._x_q_p)
        i_d, i_q = dq_currents(m.p_e, m.q_e, v_d, v_q)
        return TransientVoltages(e_q, e_d, i_d, i_q)
