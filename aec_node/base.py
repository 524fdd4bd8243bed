"""What every controller kind shares: local machine parameters, the equilibrium, the sample
handling (:class:`LocalController`), the output limit.

Every controller sees only its own machine's measurement (spm_sim.measurement.LocalMeasurement)
and its own nominal parameters (LocalMachineParams): the paper's local-information property.
The sample handling shared by all kinds lives in :class:`LocalController`:
  1. a repeated step (same ``m.step`` as the last answer) is answered from the cache, state
     untouched (lockstep re-publication is idempotent, docs/design.md);
  2. a measurement that is not finite or out of range (settings.guard), or that the E'_q source
     cannot use, is rejected: counted in ``rejected_inputs``, the adaptive/internal state is not
     touched, and u is the last valid u (STATUS_HELD) or 0 (STATUS_ZERO);
  3. without an equilibrium u = 0 (STATUS_NOT_READY), unless it is captured from this sample;
  4. otherwise the kind's control law gives u, limited to |u| <= u_max (STATUS_OK); a law
     that raises, returns nothing, or returns a value that is not a finite number is a
     rejection like a bad input (counted, said, u held or zeroed): the run goes on.
Status codes: spm_sim.interface (those of spm_msgs/ExcitationCommand).

The protocol a plug-in kind implements is :class:`ControllerKind` (its docstring is the
reference; docs/writing_a_controller.md the guide); aec_node.kinds finds and loads kinds.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar, Protocol

import numpy as np

from spm_sim.interface import STATUS_HELD, STATUS_NOT_READY, STATUS_OK, STATUS_ZERO
from spm_sim.measurement import LocalMeasurement

from .ekf import EkfEqPrime
from .estimators import (
    AlgebraicEqPrime,
    EqPrimeSource,
    MeasuredEqPrime,
    TransientVoltages,
    dq_voltages,
)
from .settings import ControllerSettings, InputGuardSettings, LimitSettings

LOG = logging.getLogger(__name__)

@dataclass(frozen=True)
class LocalMachineParams:
    """One machine's own nominal parameters, system base (H: MW·s per system MVA, not 2H).

    NaN = not given; each controller checks only what it uses (:meth:`require`).
    """

    x_d: float = math.nan
    x_q: float = math.nan
    x_d_p: float = math.nan
    x_q_p: float = math.nan
    T_d0_p: float = math.nan
    T_q0_p: float = math.nan
    H: float = math.nan
    D: float = 0.0
    mva: float = math.nan  # own rating, MVA (the EKF's P/Q noise is a fraction of it)
    # the unit's field-voltage floor and ceiling, pu, from its own exciter's data
    # (spm_sim.exciters.field_voltage_limits; NaN: no exciter data): limit modes other than
    # symmetric bound E_fd0 + u by them
    e_fd_min: float = math.nan
    e_fd_max: float = math.nan

    NAMES: ClassVar[tuple[str, ...]] = ("x_d", "x_q", "x_d_p", "x_q_p", "T_d0_p", "T_q0_p",
                                        "H", "D", "mva", "e_fd_min", "e_fd_max")

    @classmethod
    def from_dict(cls, values: dict[str, Any], ignore_unknown: bool = False
                  ) -> LocalMachineParams:
        unknown = sorted(set(values) - set(cls.NAMES))
        if unknown and not ignore_unknown:
            raise ValueError(f"LocalMachineParams: unknown key(s) {unknown}; known {cls.NAMES}")
        return cls(**{k: float(v) for k, v in values.items() if k in cls.NAMES})

    @classmethod
    def from_object(cls, obj: Any) -> LocalMachineParams:
        """From any object with these attribute names (e.g. spm_sim's MachineParams)."""
        return cls(**{k: float(getattr(obj, k)) for k in cls.NAMES if hasattr(obj, k)})

    def to_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def require(self, names: tuple[str, ...], who: str) -> None:
        """Raise a clear error if a parameter the controller uses is missing or not positive."""
        bad = [n for n in names if not (math.isfinite(getattr(self, n)) and getattr(self, n) > 0)]
        if bad:
            raise ValueError(f"{who} needs positive machine parameter(s) {bad}")

    def scaled(self, factors: dict[str, float]) -> LocalMachineParams:
        """A copy with some parameters multiplied (e.g. {'x_d_p': 1.3}: a +30% error)."""
        return replace(self, **{k: getattr(self, k) * f for k, f in factors.items()})


class ExcitationController(Protocol):
    kind: str
    rejected_inputs: int

    def capture_equilibrium(self, m0: LocalMeasurement) -> None: ...

    def update(self, m: LocalMeasurement) -> tuple[float, int]: ...

    def diagnostics(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class Equilibrium:
    """Pre-disturbance steady state of one machine, as its controller sees it."""

    v_t: float
    delta_rel: float
    v_d: float
    v_q: float
    p_e: float
    q_e: float
    e_q_prime: float
    e_d_prime: float  # NaN when the source cannot give it
    i_d: float
    i_q: float
    e_fd: float = math.nan  # the field voltage measured there (NaN: a given equilibrium)


def make_eq_prime_source(settings: ControllerSettings, params: LocalMachineParams
                         ) -> EqPrimeSource:
    """The E'_q source of settings.estimator.kind for a machine with these own parameters."""
    kind = settings.estimator.kind
    if kind == "plant":
        return MeasuredEqPrime(settings.estimator, params.x_d_p, params.x_q_p)
    if kind == "algebraic":
        return AlgebraicEqPrime(settings.estimator, params.x_d_p, params.x_q_p)
    if kind == "ekf":
        return EkfEqPrime(settings, params)
    raise ValueError(f"unknown E'_q source '{kind}'")


def rejection_reason(m: LocalMeasurement, guard: InputGuardSettings) -> str | None:
    """Why a measurement must not be used, or None when it is fine."""
    if within_guard(m, guard):  # the common case, in one expression (54 times a step)
        return None
    return guard_violation(m, guard)


def guard_violation(m: LocalMeasurement, guard: InputGuardSettings) -> str | None:
    """The first of the guard's checks that m fails, in words (None: it passes them all)."""
    if not m.is_finite():
        return "non-finite value"
    if not 0.0 < m.v_t <= guard.v_t_max:
        return f"v_t={m.v_t:g} outside (0, {guard.v_t_max:g}]"
    checks = (("omega", m.omega, guard.omega_max),
              ("delta_rel", m.delta_rel, guard.delta_rel_max),
              ("p_e", m.p_e, guard.power_max), ("q_e", m.q_e, guard.power_max),
              ("e_q_prime", m.e_q_prime, guard.e_q_prime_max))
    for name, value, limit in checks:
        if abs(value) > limit:
            return f"|{name}|={abs(value):g} > {limit:g}"
    return None


def within_guard(m: LocalMeasurement, guard: InputGuardSettings) -> bool:
    """Every quantity finite and inside the guard's ranges. A sum of finite numbers is
    finite or overflows; one with an infinity or a NaN is not (the limits may be inf)."""
    power = guard.power_max
    return (math.isfinite(m.v_t + m.delta_rel + m.omega + m.p_e + m.q_e + m.e_q_prime + m.e_fd)
            and 0.0 < m.v_t <= guard.v_t_max and abs(m.omega) <= guard.omega_max
            and abs(m.delta_rel) <= guard.delta_rel_max and abs(m.p_e) <= power
            and abs(m.q_e) <= power and abs(m.e_q_prime) <= guard.e_q_prime_max)


def limit_output(u: float, u_max: float) -> float:
    """|u| <= u_max; u_max = 0 or inf means no limit."""
    if u_max <= 0.0 or math.isinf(u_max):
        return u
    return min(max(u, -u_max), u_max)


class OutputLimit:
    """The bounds on u of a controller that is its unit's excitation system (E_fd = E_fd0 +
    u), by settings.limit.mode (docs/controllers.md, "Output limits"):

    - symmetric: |u| <= u_max (0 or inf: no limit), one band for every unit;
    - ceiling: E_fd0 + u within the unit's own field-voltage floor and ceiling
      (LocalMachineParams e_fd_min, e_fd_max; u_max not used), as an exciter's output limits
      bound its E_fd;
    - forcing: |u| <= u_max, except that while V_t is below forcing_v_t of its pre-disturbance
      value, and for forcing_hold_s after, the upper bound is the ceiling (field forcing on a
      voltage dip), the lower bound staying -u_max (and above the floor). With forcing_gain
      k > 0, u is then also at least k (V_t0 - V_t): a proportional voltage regulator's
      demand, which drives the field to its ceiling during the dip as an exciter's regulator
      does, whatever the law asks; k = 0: the law's u only.
    The state (the forcing's hold) moves with the samples' times only: the same samples give
    the same bounds in any process. A unit without exciter data (a dyr machine with no
    exciter record: no field-voltage limits) is bounded symmetrically in every mode, said
    once in a warning.
    """

    def __init__(self, limit: LimitSettings, u_max: float, params: LocalMachineParams,
                 who: str) -> None:
        self.mode = mode = limit.mode
        self.band = u_max if u_max > 0.0 and math.isfinite(u_max) else math.inf
        self.forcing_v_t = limit.forcing_v_t
        self.forcing_hold_s = limit.forcing_hold_s
        self.forcing_gain = limit.forcing_gain
        self.floor, self.ceiling = params.e_fd_min, params.e_fd_max
        if mode != "symmetric" and not (math.isfinite(self.ceiling)
                                        and math.isfinite(self.floor)):
            LOG.warning(
                "%s: limit.mode %s needs the unit's field-voltage limits (machine parameters "
                "e_fd_min, e_fd_max, from its exciter data), which this unit has not: |u| <= "
                "u_max instead", who, mode)
            self.mode = "symmetric"
        self.forcing_until = -math.inf
        self.forcing = False  # forcing now (the last sample's bounds)

    def bounds(self, m: LocalMeasurement, eq: Equilibrium) -> tuple[float, float]:
        if self.mode == "symmetric":
            return -self.band, self.band
        if not math.isfinite(eq.e_fd):
            raise ValueError(f"limit.mode {self.mode} needs the equilibrium's E_fd "
                             f"(equilibrium.source first_sample)")
        floor, head = self.floor - eq.e_fd, self.ceiling - eq.e_fd
        if self.mode == "ceiling":
            return floor, head
        if m.v_t < self.forcing_v_t * eq.v_t:
            self.forcing_until = m.t + self.forcing_hold_s
        self.forcing = m.t <= self.forcing_until + 1e-12
        return max(-self.band, floor), head if self.forcing else min(self.band, head)

    def apply(self, u: float, m: LocalMeasurement, eq: Equilibrium) -> float:
        lo, hi = self.bounds(m, eq)
        if self.forcing and self.forcing_gain > 0.0:
            u = max(u, self.forcing_gain * (eq.v_t - m.v_t))
        return min(max(u, lo), hi)


class LocalController:
    """Sample handling shared by all kinds; subclasses give the control law."""

    kind: str = "base"
    needs_equilibrium: bool = True
    # with exciter_input controller_es: E_fd = E_fd0 + u (True: the controller is the unit's
    # excitation system) or the IEEE exciter stays, u at its summing junction (False)
    replaces_exciter: ClassVar[bool] = True
    # the dataclass of the kind's section of the parameters file (plug-in kinds; the
    # built-in ones have aec_node.settings' groups)
    settings_schema: ClassVar[type | None] = None
    state_label: ClassVar[str] = ""  # name of the internal states (eig: "theta_hat1[7]")

    def __init__(self, params: LocalMachineParams, settings: ControllerSettings,
                 dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"sampling period dt must be > 0, got {dt}")
        self.params = params
        self.settings = settings
        self.dt = float(dt)
        self.rejected_inputs = 0
        self.equilibrium: Equilibrium | None = None
        self._source = make_eq_prime_source(settings, params)
        self._last_valid_u = 0.0
        self._cache: tuple[int, float, int] | None = None
        self._last_reason: str | None = None
        self._last_step: int | None = None
        self._said_raise = False
        self._u_limit = self.output_limit  # 0: the law limits its own output (or none)
        self._equilibrium_samples: list[tuple[float, ...]] = []
        if settings.equilibrium.source == "given":
            self.capture_equilibrium(self._given_equilibrium_measurement())

    # --- equilibrium ---------------------------------------------------------------------
    def _given_equilibrium_measurement(self) -> LocalMeasurement:
        eq = self.settings.equilibrium
        e_q = eq.e_q_prime if math.isfinite(eq.e_q_prime) else 0.0  # unused when algebraic
        return LocalMeasurement(machine_index=0, bus=0, step=-1, t=0.0, v_t=eq.v_t,
                                delta_rel=eq.delta_rel, omega=0.0, p_e=eq.p_e, q_e=eq.q_e,
                                e_q_prime=e_q, e_fd=0.0)

    def capture_equilibrium(self, m0: LocalMeasurement) -> None:
        """Take m0 as the pre-disturbance steady state (raises ValueError if unusable)."""
        reason = rejection_reason(m0, self.settings.guard)
        est = None if reason else self._source.estimate(m0)
        if reason or est is None:
            raise ValueError(f"{self.kind}: equilibrium measurement unusable: "
                             f"{reason or 'E_q source cannot estimate it'}")
        v_d, v_q = dq_voltages(m0.v_t, m0.delta_rel)
        e_fd = m0.e_fd if m0.step >= 0 else math.nan  # step -1: a given equilibrium
        self.equilibrium = Equilibrium(m0.v_t, m0.delta_rel, v_d, v_q, m0.p_e, m0.q_e,
                                       est.e_q_prime, est.e_d_prime, est.i_d, est.i_q, e_fd)
        self._on_equilibrium(self.equilibrium)
        LOG.debug("%s: equilibrium captured %s", self.kind, self.equilibrium)

    def _average_equilibrium(self, m: LocalMeasurement, est: TransientVoltages) -> bool:
        """Collect valid samples; once equilibrium.samples are in, their mean is the
        equilibrium (noisy sensors: the mean of N samples has 1/√N of one sample's error)."""
        self._equilibrium_samples.append((m.v_t, m.delta_rel, m.p_e, m.q_e, est.e_q_prime,
                                          est.e_d_prime, est.i_d, est.i_q, m.e_fd))
        if len(self._equilibrium_samples) < self.settings.equilibrium.samples:
            return False
        v_t, delta_rel, p_e, q_e, e_q, e_d, i_d, i_q, e_fd = (
            math.fsum(column) / len(column) for column in zip(*self._equilibrium_samples,
                                                              strict=True))
        v_d, v_q = dq_voltages(v_t, delta_rel)
        self.equilibrium = Equilibrium(v_t, delta_rel, v_d, v_q, p_e, q_e, e_q, e_d, i_d, i_q,
                                       e_fd)
        self._on_equilibrium(self.equilibrium)
        LOG.debug("%s: equilibrium averaged over %d samples %s", self.kind,
                  len(self._equilibrium_samples), self.equilibrium)
        return True

    def _on_equilibrium(self, eq: Equilibrium) -> None:
        """Subclass hook: derived equilibrium quantities, initial state."""

    # --- one sample ----------------------------------------------------------------------
    @property
    def last_step(self) -> int | None:
        """The newest sample step answered (None before the first)."""
        return self._last_step

    def is_stale(self, step: int) -> bool:
        """Whether sample ``step`` is older than the last one answered: a copy that arrived
        after a newer sample (a re-send overtaken by the next step, or on another path).
        update() would take it as a new sample and advance the controller's state again."""
        return self._last_step is not None and step < self._last_step

    def update(self, m: LocalMeasurement) -> tuple[float, int]:
        """(u, status) answering sample m.step; a repeated step returns the cached answer."""
        if self._cache is not None and self._cache[0] == m.step:
            return self._cache[1], self._cache[2]
        u, status = self._update_new_sample(m)
        self._cache = (m.step, u, status)
        self._last_step = m.step
        return u, status

    def _update_new_sample(self, m: LocalMeasurement) -> tuple[float, int]:
        reason = rejection_reason(m, self.settings.guard)
        est = None
        if reason is None:
            est = self._source.estimate(m)
            if est is None:
                reason = (self._source.unavailable_reason
                          or f"E_q source '{self._source.name}' cannot use v_t={m.v_t:g}")
        if reason is not None or est is None:
            return self._reject(m, reason or "no estimate")
        self._last_reason = None
        if self.equilibrium is None and self.needs_equilibrium:
            if self.settings.equilibrium.source != "first_sample":
                return 0.0, STATUS_NOT_READY
            if self.settings.equilibrium.samples > 1:
                if not self._average_equilibrium(m, est):
                    return 0.0, STATUS_NOT_READY
            else:
                self.capture_equilibrium(m)
        try:
            u = self._control(m, est)
        except Exception as exc:  # a kind's law failing is a rejected sample, not a crash
            if not self._said_raise:  # the traceback once, the rejections as any other
                self._said_raise = True
                LOG.warning("%s machine %d step %d: the control law raised", self.kind,
                            m.machine_index, m.step, exc_info=True)
            return self._reject(m, f"control law raised {type(exc).__name__}: {exc}")
        if type(u) is not float:  # the built-in laws' case costs one test
            if u is None:
                return self._reject(m, "control law returned nothing")
            try:
                u = float(u)
            except (TypeError, ValueError):
                return self._reject(m, f"control law returned {type(u).__name__}, not a "
                                    "number")
        if not math.isfinite(u):  # e.g. the RNC's I_q at a bolted fault on its own terminal
            return self._reject(m, f"control law undefined at v_t={m.v_t:g}")
        if self._u_limit:
            u = limit_output(u, self._u_limit)
        self._last_valid_u = u
        self._source.input_applied(u)
        return u, STATUS_OK

    def _reject(self, m: LocalMeasurement, reason: str) -> tuple[float, int]:
        self.rejected_inputs += 1
        category = reason.split("=")[0]
        if category != (self._last_reason or "").split("=")[0]:  # log changes, not every sample
            LOG.warning("%s machine %d step %d: measurement rejected (%s), total %d", self.kind,
                        m.machine_index, m.step, reason, self.rejected_inputs)
        self._last_reason = reason
        if self.equilibrium is None and self.needs_equilibrium:
            return 0.0, STATUS_NOT_READY
        if self.settings.guard.on_reject == "zero":
            u, status = 0.0, STATUS_ZERO
        else:
            u, status = self._last_valid_u, STATUS_HELD
        self._source.input_applied(u)
        return u, status

    def _control(self, m: LocalMeasurement, est: TransientVoltages) -> float:
        raise NotImplementedError

    @property
    def output_limit(self) -> float:
        """|u| limit the base class applies after the law (0: none; the built-in laws limit
        their own output)."""
        return 0.0

    def internal_state(self) -> np.ndarray:
        """The state the law carries from one sample to the next (eig linearizes it; empty
        for a static law)."""
        return np.zeros(0)

    def set_internal_state(self, xi: Sequence[float]) -> None:
        """Set what internal_state gives (eig evaluates the law at perturbed states)."""
        if len(xi):
            raise ValueError(f"{self.kind}: has no internal state to set")

    @property
    def estimator_state(self) -> int:
        """ControllerStatus.ESTIMATOR_* of the E'_q source (0: a source without a filter)."""
        return self._source.state

    def diagnostics(self) -> dict[str, Any]:
        return {"kind": self.kind, "rejected_inputs": self.rejected_inputs,
                "last_step": self._last_step, "last_rejection": self._last_reason,
                "estimates": [], "e_q_tilde": math.nan, "lyapunov_w": math.nan,
                "estimator": self._source.diagnostics()}


class NoController(LocalController):
    """u = 0 always: the IEEE exciters alone."""

    kind = "none"
    needs_equilibrium = False
    replaces_exciter = False

    def _control(self, m: LocalMeasurement, est: TransientVoltages) -> float:
        return 0.0


class ControllerKind(LocalController):
    """The protocol of a controller kind: subclass it, register it (aec_node.kinds).

    Class attributes:
      kind              the name (equal to the entry point's name; the status messages and
                        the recording carry it)
      settings_schema   a dataclass with a default for every field and a field ``u_max``
                        (pu, 0 = no limit): the kind's section of the parameters file, under
                        its name (``pss: {k: 20.0}`` or ``pss.k``); unknown keys are refused;
                        a ``__post_init__`` may refuse bad values (ValueError)
      replaces_exciter  with exciter_input controller_es: True, E_fd = E_fd0 + u (the
                        controller is the unit's excitation system, like aec and rnc); False,
                        the IEEE exciter stays and u enters at its summing junction (like a
                        power-system stabilizer). avr_summing and direct_efd do not ask.
      needs_equilibrium True (default): no u (0, STATUS_NOT_READY) before the equilibrium
      state_label       name of the internal states in eig's output

    What it receives: ``self.params`` (LocalMachineParams: its own machine's nominal
    parameters, system base, NaN where not given; ``params.require(...)`` for a clear
    error), ``self.section`` (its settings_schema instance), ``self.settings`` (all of them:
    estimator, guard, equilibrium), ``self.dt`` (the sampling period, s); in
    ``on_equilibrium(eq)`` the equilibrium (Equilibrium: V_t, δ̃, V_d, V_q, P_e, Q_e, E'_q,
    E'_d, I_d, I_q); in ``control(m, est)`` each new local sample (LocalMeasurement: t,
    step, V_t, δ̃, ω, P_e, Q_e, E'_q, E_fd of its own machine) and the E'_q source's estimate
    (TransientVoltages: E'_q, E'_d, I_d, I_q).

    What it returns: ``control`` returns u (pu, float), before the output limit. The status
    is the base class's: STATUS_OK for a u it used, STATUS_HELD/ZERO for a rejection,
    STATUS_NOT_READY before the equilibrium.

    What the base class does for it: answers a repeated step from its cache (state
    untouched); rejects non-finite or out-of-range samples (settings.guard) and samples the
    E'_q source cannot use; makes the E'_q estimate (settings.estimator); captures or
    averages the equilibrium; turns a law that raises, returns None or a non-finite value
    into a counted rejection (``rejected_inputs``) with u held or zeroed
    (guard.on_reject); limits |u| to ``section.u_max``; gives the plant the same limit.

    Diagnostics (optional): ``diagnostics()`` returns the base's dict updated with the
    kind's own entries; the recording's ControllerStatus carries ``estimates`` (a list of
    floats: its internal states, say), ``e_q_tilde`` and ``lyapunov_w`` when present, and
    always the kind, the step and the rejected count. Internal state (optional, for eig):
    ``internal_state()`` / ``set_internal_state(xi)``, linearized like the AEC's estimates.

    What it must not do: read any other machine's data. It gets none: a controller is built
    from its own machine's parameters (aec_node.controllers.local_machine_params) and fed its
    own machine's samples only, offline (ControllerBank) and over ROS, where each node
    subscribes to its own /machine_NN topics only (the graph test checks it on the live
    system); nor may it open files, sockets or topics to get them, which no check can stop
    in Python: the protocol forbids it and a kind that does is not local.
    """

    kind = "plugin"

    def __init__(self, params: LocalMachineParams, settings: ControllerSettings,
                 dt: float) -> None:
        self.params = params
        self.settings = settings
        self.dt = float(dt)
        self.section = settings.section(self.kind)
        self.setup()
        super().__init__(params, settings, dt)

    def setup(self) -> None:
        """Derived constants and the initial state, once (self.params, section, dt set)."""

    def on_equilibrium(self, eq: Equilibrium) -> None:
        """The equilibrium is known (captured, averaged or given): derived quantities."""

    def control(self, m: LocalMeasurement, est: TransientVoltages) -> float:
        """u for a new valid sample, before the limit; advance the internal state here."""
        raise NotImplementedError(f"{type(self).__name__}.control")

    @property
    def output_limit(self) -> float:
        return float(self.section.u_max)

    def _on_equilibrium(self, eq: Equilibrium) -> None:
        self.on_equilibrium(eq)

    def _control(self, m: LocalMeasurement, est: TransientVoltages) -> float:
        return self.control(m, est)
