"""IEEE Std 421.5-2016 DC1C and AC4C excitation-system models, vectorized over units.

Each bank holds every unit of one exciter type. States are stacked **unit-major**: unit 0's
states, then unit 1's, ...; within a unit they appear in the bank's canonical order
(``DC1CBank.STATE_ORDER``, ``AC4CBank.STATE_ORDER``) with the states a zero time constant removes
left out. ``state_offsets[i]:state_offsets[i+1]`` are unit i's states, ``state_names[i]`` their
names, ``state_index(i, name)`` one global index.

``make_exciter_bank(kind, params_list, **options)`` builds one bank (one module per model
family, as in ANDES: ``dc1c``, ``ac4c``; what they share in ``common``). PSS/E IEEEX1 and
EXDC2 (from dyr files) are DC1C banks with ANDES's variations (``dc1c.IEEEX1Bank``,
``dc1c.EXDC2Bank``: K_E as given, V_T-scaled V_R limits, speed times E_FD out); PSS/E EXST1
as ANDES defines it is ``exst1.EXST1Bank`` (a ``stator_input`` bank where K_C != 0: its
output limits read I_FD); ESDC2A a DC1C bank too (``dc1c.ESDC2ABank``),
ESST3A ``esst3a.ESST3ABank`` (its E_FD reads the stator: ``stator_input``) and SEXS
``sexs.SEXSBank``.

Inputs per unit: terminal voltage V_T (pu), supplementary signal u at the AVR summing junction
(error = V_REF + u - V_C, paper Remark 4) and field current I_FD (the K_C terms of AC4C
and EXST1, ESST3A's compound source).
Output: E_FD in exciter per unit, the same E_FD as in the machine equation
T'_d0 dE'_q/dt = -E_q + E_FD.

Limits.
- Non-windup limits (DC1C V_R in [V_RMIN, V_RMAX], DC1C E_FD >= E_FDMIN, AC4C E_FD in
  [V_RMIN, V_RMAX - K_C I_FD]): inside ``derivatives`` a state at or beyond a limit whose raw
  derivative pushes further out gets derivative 0, and ``jacobian`` zeroes that state's row under
  the same test, so the two are consistent; the test is evaluated at every call, from the x,
  V_T, u passed in. ``box_limits(ifd)`` gives every state's (lower, upper) limit, ``clamp``
  puts the states back inside them. The state leaves the limit as soon as its raw derivative
  points inward. When a state reaches its limit within an implicit step, the plain trapezoid
  equations can have no solution under this rule (frozen: the step ends short of the limit;
  free: beyond it); the project's solver (spm_sim.dae, projected trapezoid) replaces the rows
  of states at a limit by x_i = limit, which these zero Jacobian rows allow.
- Windup (plain) limit: AC4C's error clamp to [V_IMIN, V_IMAX] is algebraic; its slope (and so
  the Jacobian through it) is 0 while clamped.

Zero time constants: T_R = 0 removes the transducer state (V_C = V_T); T_B = 0 removes the
lead-lag state (gain 1; then T_C must be 0 too). T_A, T_E (DC1C) must be > 0; T_F must be > 0
unless K_F = 0.

Sources (the standard itself was not read; these are public transcriptions of it):
- sample data: ORNL GridKit GridKit/Model/PhasorDynamics/Exciter/DC1C/model.yaml and
  AC4C/model.yaml (IEEE 421.5-2016 typical values);
- DC1C block structure (lead-lag on e - V_F, non-windup V_R limit, exciter integrator with
  lower limit E_FDMIN, rate feedback sK_F/(1+sT_F) from E_FD, V_REF = V_T0 + V_R0/K_A): RTE
  Dynawo .../VoltageRegulators/Standard/Dc1c.mo ("IEEE excitation system type DC1C");
- AC4C block structure (input limiter, gates, lead-lag, K_A/(1+sT_A) with a non-windup output
  limit): Dynawo-based Ac4c.mo (gautierbureau/dynawo fork, "AC4C model (2016 standard)");
  the K_C I_FD term on the limits: ANDES andes/models/exciter/exac4.py (PSS/E EXAC4, both
  limits, applied there as a plain clip of the output);
- quadratic saturation: OpenIPSL NonElectrical/Functions/SE.mo (PSS/E form);
- K_E rule: CIM ExcDC2A / ExcIEEEDC1A ("if K_E is entered as zero, the model calculates an
  effective K_E such that the initial V_R is zero"); option: OpenIPSL
  calculate_dc_exciter_params.mo (PSS/E PAGV2 15.2.4).
UEL/OEL/SCL inputs and load compensation (R_C, X_C) are not modelled; V_T-scaled limits
only as IEEEX1's V_R limits.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.optimize import brentq

from .ac4c import AC4C_DEFAULTS, AC4CBank
from .common import ExciterBankBase, ExciterInitError, Saturation
from .dc1c import DC1C_DEFAULTS, DC1CBank, ESDC2ABank, EXDC2Bank, IEEEX1Bank
from .esst3a import ESST3ABank
from .exst1 import EXST1Bank
from .sexs import SEXSBank

__all__ = ["AC4C_DEFAULTS", "DC1C_DEFAULTS", "AC4CBank", "DC1CBank", "ESDC2ABank",
           "ESST3ABank", "EXDC2Bank", "EXST1Bank", "ExciterBank", "ExciterBankBase",
           "ExciterInitError", "IEEEX1Bank", "SEXSBank", "Saturation", "field_voltage_limits",
           "make_exciter_bank"]

ExciterBank = DC1CBank | AC4CBank | EXST1Bank | ESST3ABank | SEXSBank
BANKS: dict[str, type[ExciterBank]] = {"DC1C": DC1CBank, "AC4C": AC4CBank,
                                       "IEEEX1": IEEEX1Bank, "EXDC2": EXDC2Bank,
                                       "EXST1": EXST1Bank, "ESDC2A": ESDC2ABank,
                                       "ESST3A": ESST3ABank, "SEXS": SEXSBank}


def make_exciter_bank(kind: str, params_list: Sequence[Mapping[str, float]],
                      **options) -> ExciterBank:
    """Bank for ``kind`` in BANKS (case-insensitive); options go to the class."""
    try:
        cls = BANKS[kind.upper()]
    except KeyError:
        raise ValueError(f"unknown exciter kind {kind!r}; known: {sorted(BANKS)}") from None
    return cls(params_list, **options)


def field_voltage_limits(kind: str, params: Mapping[str, float], efd0: float
                         ) -> tuple[float, float]:
    """(floor, ceiling) of the field voltage E_FD the unit's exciter can give in steady
    state, with the unit at E_FD0 before the disturbance; (nan, nan) for a unit without an
    exciter ("none").

    SEXS: (E_MIN, E_MAX); ESST3A: V_BMAX times (V_MMIN, V_MMAX), the floor at most 0.
    AC4C, EXST1: the regulator's output limits (V_RMIN, V_RMAX): E_FD is that output, limited
    to [V_RMIN, V_RMAX - K_C I_FD] (EXST1: both lowered by K_C I_FD); with K_C > 0 the
    ceiling is lower by K_C I_FD (the bound returned is then the larger V_RMAX). DC1C: the
    ceiling is the E_FD at which the exciter in steady state needs V_R = V_RMAX,
    E (K_E + S_E(E)) = V_RMAX, with K_E as the bank computes it at E_FD0; the floor is
    E_FDMIN where given, else 0 (no reversed field in steady state).
    """
    if kind == "none":
        return float("nan"), float("nan")
    bank = make_exciter_bank(kind, [params])
    p = {k: float(v[0]) for k, v in bank.params.items()}
    if isinstance(bank, AC4CBank | EXST1Bank):  # E_FD is the regulator's limited output
        return p["V_RMIN"], p["V_RMAX"]
    if isinstance(bank, SEXSBank):  # E_FD is the anti-windup lag's output
        return p["E_MIN"], p["E_MAX"]
    if isinstance(bank, ESST3ABank):  # E_FD = V_B V_M, V_B in [0, V_BMAX]
        return min(0.0, p["V_BMAX"] * p["V_MMIN"]), p["V_BMAX"] * p["V_MMAX"]
    bank.initialize(np.array([efd0]), np.array([1.0]))
    k_e = float(bank.ke[0])

    def excess(e: float) -> float:
        return e * (k_e + float(bank.sat.se(np.array([e]))[0])) - p["V_RMAX"]
    floor = p["E_FDMIN"] if np.isfinite(p["E_FDMIN"]) else 0.0
    high = max(2.0 * efd0, 2.0)
    while excess(high) < 0.0 and high < 1e3:  # no saturation: K_E alone bounds E_FD
        high *= 2.0
    return floor, float(brentq(excess, max(efd0, 1e-6), high))
