"""Power system stabilizers, vectorized over units: PSS/E IEEEST and ST2CUT as ANDES 2.0
defines them (andes/models/pss/ieeest.py, st2cut.py, pssbase.py; their blocks in
andes/core/block.py).

A stabilizer's output V_SS joins its unit's exciter at the summing junction, where ANDES's
PSS adds its ``vsout`` to the exciter's ``vi`` (spm_sim.spm_model passes every exciter bank
u + V_SS as its input ``u``; spm_sim.exciters.common says so for the banks).

Input signals (MODE; ST2CUT's MODE2 the same), as ANDES's Switcher ``SW`` picks them:
    0  none (ST2CUT: the input is off)
    1  rotor speed deviation ω/ω_s (pu)
    3  electrical torque τ_e on the machine's MVA base (ANDES: te / SnSb, SnSb = S_n/S_b)
Modes 2 (bus frequency), 4 (ANDES's "accelerating power", τ_m - τ_m0), 5 (bus voltage) and
6 (its derivative) are not modelled and refused naming the unit; ANDES's shipped files use
modes 1 and 3 only (ieee14.dyr, wecc_full.dyr).

IEEEST: sig -> Lag2ndOrd(1, A1, A2) -> LeadLag2ndOrd(A3, A4, A5, A6) -> LeadLag(T1, T2)
    -> LeadLag(T3, T4) -> gain KS -> WashoutOrLag(T5 s/(1 + T6 s)) -> clip(LSMIN, LSMAX).
ST2CUT: K1/(1 + s T1) sig1 + K2/(1 + s T2) sig2 -> WashoutOrLag(T3 s/(1 + T4 s))
    -> LeadLag(T5, T6) -> LeadLag(T7, T8) -> LeadLag(T9, T10) -> clip(LSMIN, LSMAX).
Every block is ANDES's: a lead-lag whose pole time constant is 0 is the gain alone (its
zero_out), a Lag or second-order filter with zero time constants keeps ANDES's state with
a zero time constant, whose trapezoid equation 0 = f_n + f_{n+1} holds f at 0 from the
steady start: its algebraic limit is used here (a lag with T = 0 is its gain, Lag2ndOrd
with A2 = 0 a first-order lag A1, with A1 = A2 = 0 the signal itself). The output clip is
ANDES's Limiter (IEEEST) or GainLimiter (ST2CUT): algebraic, slope 0 at and beyond a limit.

So each unit is a linear state space x' = A x + B s, v = C x + D s in its inputs
s = (ω, τ_e) (ω the speed's deviation from synchronous in rad/s, τ_e on the system base,
as the plant has them), then V_SS = clip(v, LSMIN, LSMAX); the bank stacks the units' (A, B, C,
D) block-diagonally (unit-major states). Its initial state is the steady state at the
initial inputs (V_SS = 0 through the washout), which is ANDES's initialization.

Not modelled, refused naming the unit: the modes above, the voltage-enabled output (VCU,
VCL other than 0, which ANDES reads as ±999: always on), no washout (IEEEST T5 = 0, ST2CUT
T3 = 0: a lag whose steady output ANDES's exciter initialization leaves out), washout time
constants (IEEEST T6, ST2CUT T4) <= 0, negative time constants, LSMIN > LSMAX. The remote
bus BUSR only matters for the modes and the output enabling not modelled: ignored.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from spm_sim.units import OMEGA_S

log = logging.getLogger(__name__)

# the dyr records' order after BUS 'MODEL' ID (PSS/E; ANDES psse-dyr.yaml)
IEEEST_FIELDS = ("MODE", "BUSR", "A1", "A2", "A3", "A4", "A5", "A6", "T1", "T2", "T3", "T4",
                 "T5", "T6", "KS", "LSMAX", "LSMIN", "VCU", "VCL")
ST2CUT_FIELDS = ("MODE", "BUSR", "MODE2", "BUSR2", "K1", "K2", "T1", "T2", "T3", "T4", "T5",
                 "T6", "T7", "T8", "T9", "T10", "LSMAX", "LSMIN", "VCU", "VCL")
MODES = {0: "none", 1: "rotor speed deviation", 3: "electrical torque on the machine base"}
REFUSED_MODES = {2: "bus frequency deviation", 4: "accelerating power",
                 5: "bus voltage", 6: "derivative of the bus voltage"}


class StabilizerError(ValueError):
    """Stabilizer data the bank does not simulate (names the unit)."""


@dataclass
class _SS:
    """One unit's linear system so far: x' = a x + b s, y = c x + d s, s = (ω, τ_e)."""

    a: np.ndarray  # n x n
    b: np.ndarray  # n x 2
    c: np.ndarray  # n
    d: np.ndarray  # 2

    @classmethod
    def signal(cls, d: np.ndarray) -> _SS:
        return cls(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros(0), np.asarray(d, float))

    def then(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float) -> _SS:
        """This system followed by the SISO block (a, b, c, d) (k states)."""
        n, k = len(self.c), len(c)
        big = np.zeros((n + k, n + k))
        big[:n, :n] = self.a
        big[n:, :n] = np.outer(b, self.c)
        big[n:, n:] = a
        return _SS(big, np.vstack([self.b, np.outer(b, self.d)]),
                   np.concatenate([d * self.c, c]), d * self.d)

    def plus(self, other: _SS) -> _SS:
        n, k = len(self.c), len(other.c)
        big = np.zeros((n + k, n + k))
        big[:n, :n], big[n:, n:] = self.a, other.a
        return _SS(big, np.vstack([self.b, other.b]), np.concatenate([self.c, other.c]),
                   self.d + other.d)


# ANDES's blocks as SISO state spaces (a, b, c, d)
def _gain(k: float):
    return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(k)


def _lag(k: float, t: float):
    """Lag K/(1 + sT); T = 0: the gain (ANDES's zero-time-constant state)."""
    if t == 0.0:
        return _gain(k)
    return np.array([[-1.0 / t]]), np.array([k / t]), np.array([1.0]), 0.0


def _lead_lag(t1: float, t2: float, k: float = 1.0):
    """LeadLag K(1 + sT1)/(1 + sT2) with ANDES's zero_out: T2 <= 0 is the gain K."""
    if t2 <= 0.0:
        return _gain(k)
    r = t1 / t2
    return np.array([[-1.0 / t2]]), np.array([1.0 / t2]), np.array([k * (1.0 - r)]), k * r


def _washout(p: Mapping[str, float], kind: str, unit: str, t_name: str, k_name: str):
    """ANDES's WashoutOrLag sK/(1 + sT) with T = p[t_name], K = p[k_name]; its lag form for
    K = 0 (zero_out: no washout) is not modelled, and T must be > 0: both refused."""
    t, k = p[t_name], p[k_name]
    if not t > 0.0:
        raise StabilizerError(f"{kind} {unit}: the washout's {t_name} must be > 0")
    if not k > 0.0:
        raise StabilizerError(f"{kind} {unit}: {k_name} = 0 (no washout: a lag) is not "
                              "modelled")
    return np.array([[-1.0 / t]]), np.array([1.0 / t]), np.array([-k / t]), k / t


def _lag_2nd(k: float, t1: float, t2: float):
    """Lag2ndOrd K/(1 + sT1 + s²T2), states (x, y) as ANDES's, y' = x; T2 = 0: a first
    order lag T1, or with T1 = 0 the gain."""
    if t2 == 0.0:
        return _lag(k, t1)
    return (np.array([[-t1 / t2, -1.0 / t2], [1.0, 0.0]]), np.array([k / t2, 0.0]),
            np.array([0.0, 1.0]), 0.0)


def _lead_lag_2nd(t1: float, t2: float, t3: float, t4: float):
    """LeadLag2ndOrd (1 + sT3 + s²T4)/(1 + sT1 + s²T2), states (x1, x2) as ANDES's;
    T2 <= 0: passes the signal (its zero_out)."""
    if t2 <= 0.0:
        return _gain(1.0)
    a = np.array([[-t1 / t2, -1.0 / t2], [1.0, 0.0]])
    q = t4 / t2
    return a, np.array([1.0 / t2, 0.0]), np.array([t3 - q * t1, 1.0 - q]), q


def _signal(mode: float, sn_sb: float, unit: str, model: str, which: str) -> np.ndarray:
    """The input's (dω, dτ_e) coefficients: mode 1 ω/ω_s, mode 3 τ_e S_b/S_n."""
    if mode not in MODES:
        what = REFUSED_MODES.get(int(mode), "unknown") if float(mode).is_integer() else \
            "unknown"
        raise StabilizerError(f"{model} {unit}: {which} = {mode:g} ({what}) is not modelled; "
                              f"modelled: {', '.join(f'{k} {v}' for k, v in MODES.items())}")
    return np.array([1.0 / OMEGA_S if mode == 1 else 0.0, 1.0 / sn_sb if mode == 3 else 0.0])


class StabilizerBankBase:
    """Units of one stabilizer model (module docstring): the stacked linear system and
    the output limit."""

    KIND = ""

    def __init__(self, params_list: Sequence[Mapping[str, float]], sn_sb: np.ndarray,
                 names: Sequence[str] | None = None):
        self.n_units = n = len(params_list)
        self.names = list(names) if names is not None else [f"unit {k}" for k in range(n)]
        self.params = [dict(p) for p in params_list]
        systems = []
        for k, p in enumerate(self.params):
            self._check_common(p, self.names[k])
            systems.append(self._unit_system(p, float(sn_sb[k]), self.names[k]))
        self.lo = np.array([p["LSMIN"] for p in self.params], dtype=float)
        self.hi = np.array([p["LSMAX"] for p in self.params], dtype=float)
        sizes = [len(s.c) for s in systems]
        self.state_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.n_states = int(self.state_offsets[-1])
        self.A = sp.block_diag([s.a for s in systems], format="csr") if self.n_states else \
            sp.csr_matrix((0, 0))
        self.A.resize((self.n_states, self.n_states))
        self.unit_of = np.repeat(np.arange(n), sizes)  # per state, its unit (bank order)
        b = np.vstack([s.b for s in systems]) if self.n_states else np.zeros((0, 2))
        self.b_omega = b[:, 0]  # per state: its unit's ω enters with this weight
        self.b_te = b[:, 1]
        self.c = np.concatenate([s.c for s in systems]) if self.n_states else np.zeros(0)
        self.d = np.array([s.d for s in systems]).reshape(n, 2)

    def _check_common(self, p: Mapping[str, float], unit: str) -> None:
        if p["LSMIN"] > p["LSMAX"]:
            raise StabilizerError(f"{self.KIND} {unit}: LSMIN > LSMAX")
        if p["VCU"] != 0.0 or p["VCL"] != 0.0:
            raise StabilizerError(f"{self.KIND} {unit}: VCU, VCL other than 0 (the output "
                                  "enabled by the bus voltage) are not modelled")
        neg = [k for k, v in p.items() if k.startswith(("T", "A")) and v < 0.0]
        if neg:
            raise StabilizerError(f"{self.KIND} {unit}: negative time constant(s) "
                                  f"{', '.join(neg)}")

    def _unit_system(self, p: Mapping[str, float], sn_sb: float, unit: str) -> _SS:
        raise NotImplementedError

    def unit_states(self, k: int) -> np.ndarray:
        return np.arange(self.state_offsets[k], self.state_offsets[k + 1])

    def _pre(self, xs: np.ndarray, omega: np.ndarray, te: np.ndarray) -> np.ndarray:
        v = self.d[:, 0] * omega + self.d[:, 1] * te
        if self.n_states:
            v = v + np.bincount(self.unit_of, weights=self.c * xs, minlength=self.n_units)
        return v

    def state_labels(self) -> list[tuple[int, str]]:
        """(unit, name) of each state, in bank order (spm_sim.banks.bank_states): a unit's
        states are its blocks' in the order of its linear system."""
        first = self.state_offsets[self.unit_of]
        return [(int(u), f"x{k - int(f)}") for k, (u, f) in
                enumerate(zip(self.unit_of, first, strict=True))]

    def output(self, xs: np.ndarray, omega: np.ndarray, te: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """V_SS per unit and its slope through the output limit (1 inside, 0 at or beyond
        a limit, as ANDES's Limiter flags are)."""
        v = self._pre(xs, omega, te)
        inside = (v > self.lo) & (v < self.hi)
        return np.clip(v, self.lo, self.hi), inside.astype(float)

    def derivatives(self, xs: np.ndarray, omega: np.ndarray, te: np.ndarray) -> np.ndarray:
        u = self.unit_of
        return self.A @ xs + self.b_omega * omega[u] + self.b_te * te[u]

    def initialize(self, omega0: np.ndarray, te0: np.ndarray) -> np.ndarray:
        """The steady state at the initial inputs; its V_SS is 0 (the washout)."""
        if not self.n_states:
            return np.zeros(0)
        u = self.unit_of
        rhs = -(self.b_omega * np.asarray(omega0)[u] + self.b_te * np.asarray(te0)[u])
        x0 = spla.spsolve(sp.csc_matrix(self.A), rhs) if self.n_states > 1 else \
            rhs / self.A.toarray()[0, 0]
        x0 = np.atleast_1d(np.asarray(x0, dtype=float))
        vss0 = self.output(x0, omega0, te0)[0]
        log.debug("%s init: %d units, V_SS0 max %.1e", self.KIND, self.n_units,
                  float(np.max(np.abs(vss0))) if len(vss0) else 0.0)
        return x0


class IEEESTBank(StabilizerBankBase):
    """IEEEST units (module docstring)."""

    KIND = "IEEEST"

    def _unit_system(self, p, sn_sb, unit):
        washout = _washout(p, self.KIND, unit, "T6", "T5")  # refused before the rest
        s = _SS.signal(_signal(p["MODE"], sn_sb, unit, self.KIND, "MODE"))
        s = s.then(*_lag_2nd(1.0, p["A1"], p["A2"]))
        s = s.then(*_lead_lag_2nd(p["A3"], p["A4"], p["A5"], p["A6"]))
        s = s.then(*_lead_lag(p["T1"], p["T2"]))
        s = s.then(*_lead_lag(p["T3"], p["T4"]))
        s = s.then(*_gain(p["KS"]))
        return s.then(*washout)


class ST2CUTBank(StabilizerBankBase):
    """ST2CUT units (module docstring)."""

    KIND = "ST2CUT"

    def _unit_system(self, p, sn_sb, unit):
        washout = _washout(p, self.KIND, unit, "T4", "T3")  # refused before the rest
        one = _SS.signal(_signal(p["MODE"], sn_sb, unit, self.KIND, "MODE"))
        two = _SS.signal(_signal(p["MODE2"], sn_sb, unit, self.KIND, "MODE2"))
        s = one.then(*_lag(p["K1"], p["T1"])).plus(two.then(*_lag(p["K2"], p["T2"])))
        s = s.then(*washout)
        s = s.then(*_lead_lag(p["T5"], p["T6"]))
        s = s.then(*_lead_lag(p["T7"], p["T8"]))
        return s.then(*_lead_lag(p["T9"], p["T10"]))


StabilizerBank = IEEESTBank | ST2CUTBank
BANKS: dict[str, type[StabilizerBankBase]] = {"IEEEST": IEEESTBank, "ST2CUT": ST2CUTBank}
FIELDS = {"IEEEST": IEEEST_FIELDS, "ST2CUT": ST2CUT_FIELDS}
