"""PSS/E GENROU round-rotor machine (sixth order, quadratic saturation), vectorized, with the
equations exactly as ANDES 2.0 defines them (andes/models/synchronous/genrou.py with
genbase.py's GENBase and Flux0: no stator flux transients, no speed in the stator voltages).

States per machine, and where they sit in the plant's x (spm_sim.spm_model):
    δ, ω            x[j], x[m + j]            as for the two-axis machine
    E'_d            x[2m + j]                 the paper's sign: E'_d = -e'_d(ANDES)
    E'_q            x[3m + j]                 = e'_q(ANDES), the field's transient flux
    ψ_kd, ψ_kq      x[4m + j], x[5m + j]      ANDES's e''_d, e''_q (the damper fluxes)
ANDES's d-axis: v_d = V sin(δ - θ), v_q = V cos(δ - θ) (Sauer-Pai), i.e. -V_d and V_q of
spm_sim.machines; the network injection I_r + jI_i = (I_d + jI_q)(sin δ - j cos δ) is the
same formula as there. With γ_d1 = (x''_d - x_l)/(x'_d - x_l), γ_q1 = (x''_q - x_l)/(x'_q -
x_l), γ_d2 = (x'_d - x''_d)/(x'_d - x_l)^2, γ_q2 = (x'_q - x''_q)/(x'_q - x_l)^2,
γ_qd = (x_q - x_l)/(x_d - x_l), e'_d = -E'_d:
    ψ''_d = γ_d1 E'_q + γ_d2 (x'_d - x_l) ψ_kd,  ψ''_q = γ_q1 e'_d + (1 - γ_q1) ψ_kq
    |ψ''| = hypot(ψ''_d, ψ''_q);  S_e = B (|ψ''| - A)^2 / |ψ''| for |ψ''| >= A, else 0
      (A, B through (1.0, S(1.0)), (1.2, S(1.2)), ANDES ExcQuadSat; S(1.2) = 0 read as 1)
    stator (r_a, x''_d = x''_q):  v_q + r_a I_q = ψ''_d - x''_d I_d,
                                  v_d + r_a I_d = ψ''_q + x''_q I_q
    τ_e = v_q I_q + v_d I_d + r_a (I_d^2 + I_q^2);  P_e = v_d I_d + v_q I_q,
    Q_e = v_q I_d - v_d I_q
    X_ad I_fd = E'_q + (x_d - x'_d)(γ_d1 I_d - γ_d2 ψ_kd + γ_d2 E'_q) + S_e ψ''_d
    X_aq I_1q = e'_d + (x_q - x'_q)(γ_q2 e'_d - γ_q2 ψ_kq - γ_q1 I_q) + S_e γ_qd ψ''_q
    T'_d0 dE'_q/dt = E_fd - X_ad I_fd,    T'_q0 de'_d/dt = -X_aq I_1q
    T''_d0 dψ_kd/dt = -ψ_kd + E'_q - (x'_d - x_l) I_d
    T''_q0 dψ_kq/dt = -ψ_kq + e'_d + (x'_q - x_l) I_q
    dδ/dt = ω,  dω/dt = ω_s/(2H) (τ_m - τ_e - D ω/ω_s)
The exciter's field current input is X_ad I_fd (= E_fd in steady state). The initial state
follows ANDES (after OpenIPSL's GENROU.mo): δ from the sub-transient flux behind
r_a + j x''_d and the saturated q-axis.

A classical unit (PSS/E GENCLS, ANDES GENCLS: a constant E' behind r_a + j x'_d) is the same
equations with x_d = x_q = x'_d = x'_q = x''_d, x_l = 0 and no saturation: then ψ''_d = E'_q,
ψ''_q = e'_d = 0, X_ad I_fd = X_aq I_1q + ... = E'_q, so E'_q and E'_d stand still; E_fd
does not enter its E'_q row (a controller's u on such a unit has nothing to act on: PSS/E's
and ANDES's GENCLS have no field), and its damper rows are set to 0 (they feed nothing).

A salient-pole unit (PSS/E GENSAL; its equations as OpenIPSL's GENSAL, which its authors
verified against PSS/E, and IEEE Std 1110-2019 model 2.1) is the same equations with
x'_q = x_q and T'_q0 = inf: no q-axis transient winding (e'_d stays 0; its row is zero), one
q-axis damper whose flux is ψ''_q = (1 - γ_q1) ψ_kq with T''_q0 dψ''_q/dt = -ψ''_q +
(x_q - x''_q) I_q. Its saturation differs: on the d-axis only, a function of E'_q (not of
|ψ''|):  X_ad I_fd = (as above, without S_e ψ''_d) + S_e(E'_q) E'_q,  X_aq I_1q = e'_d.
ANDES 2.0 has no GENSAL (its dyr reader maps one to GENROU with x'_q = x'_d); unsaturated, a
GENSAL equals ANDES's GENROU with x'_q = x_q, the comparison test/test_gensal.py makes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spm_sim.units import OMEGA_S

# gradient rows: the inputs every GENROU quantity depends on
D_DELTA, D_ED, D_EQ, D_KD, D_KQ, D_VR, D_VI = range(7)
N_IN = 7


@dataclass
class GenrouParams:
    """Per-machine GENROU data on the system base (arrays)."""

    xd: np.ndarray
    xq: np.ndarray
    xd1: np.ndarray
    xq1: np.ndarray
    xd2: np.ndarray
    xl: np.ndarray
    ra: np.ndarray
    Td10: np.ndarray
    Tq10: np.ndarray
    Td20: np.ndarray
    Tq20: np.ndarray
    S10: np.ndarray
    S12: np.ndarray
    H: np.ndarray
    D: np.ndarray
    classical: np.ndarray | None = None  # bool per machine: a GENCLS (module docstring)
    salient: np.ndarray | None = None  # bool per machine: a GENSAL (module docstring)


@dataclass
class GenrouPoint:
    """The machines' algebraic quantities at one point, and optionally their gradients
    (shape (7, m), rows D_DELTA ... D_VI)."""

    vd: np.ndarray
    vq: np.ndarray
    i_d: np.ndarray
    i_q: np.ndarray
    pe: np.ndarray
    qe: np.ndarray
    te: np.ndarray
    ir: np.ndarray
    ii: np.ndarray
    ifd: np.ndarray  # X_ad I_fd
    xaq: np.ndarray  # X_aq I_1q
    se: np.ndarray  # S_e(|ψ''|); a GENSAL's S_e(E'_q)
    grad: dict[str, np.ndarray] | None = None


def quadratic_saturation(s10: np.ndarray, s12: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of S_e = B (ψ - A)^2 / ψ through (1.0, S10), (1.2, S12), as ANDES ExcQuadSat
    computes them for GENROU (S12 = 0 taken as 1; S10 = 0 gives B = 0: no saturation)."""
    s12 = np.where(s12 == 0.0, 1.0, s12)
    e1, e2 = 1.0, 1.2
    a = np.sqrt(s10 * e1 / (s12 * e2))
    with np.errstate(divide="ignore", invalid="ignore"):
        sat_a = e2 - (e1 - e2) / (a - 1.0)
    sat_b = np.where(a != 0.0, s12 * e2 * (a - 1.0) ** 2 / (e1 - e2) ** 2, 0.0)
    return np.where(np.isfinite(sat_a), sat_a, 0.0), sat_b


class GenrouBank:
    """GENROU machines (module docstring), the same role as spm_sim.machines.MachineBank."""

    kind = "genrou"
    classical = False
    n_extra_per_machine = 2  # ψ_kd, ψ_kq after the 4m block of x

    def __init__(self, p: GenrouParams, bus_rows: np.ndarray):
        self.p = p
        self.m = len(p.xd)
        self.bus_rows = np.asarray(bus_rows, dtype=int)
        cls = np.zeros(self.m, dtype=bool) if p.classical is None else p.classical.astype(bool)
        self.dampers = (~cls).astype(float)  # 0: a classical unit's damper rows held at 0
        self.salient = (np.zeros(self.m, dtype=bool) if p.salient is None
                        else p.salient.astype(bool))
        # a GENSAL's q-axis does not saturate (1.0: no GENSAL, the arrays' work saved)
        self.any_salient = bool(self.salient.any())
        self.q_sat = (~self.salient).astype(float) if self.any_salient else 1.0
        if np.any(self.salient & ~((p.xq1 == p.xq) & (p.Tq10 == np.inf))):
            raise ValueError("GENROU: a salient-pole (GENSAL) unit needs x'_q = x_q and "
                             "T'_q0 = inf (no q-axis transient winding)")
        same = np.ones(self.m, dtype=bool)
        for v in (p.xq, p.xd1, p.xq1, p.xd2):
            same &= v == p.xd
        if np.any(cls & ~(same & (p.xl == 0.0) & (p.S10 == 0.0) & (p.xd1 > 0.0))):
            raise ValueError("GENROU: a classical unit needs x_d = x_q = x'_d = x'_q = x''_d > 0,"
                             " x_l = 0 and S(1.0) = 0")
        bad = np.flatnonzero(~cls & (~(p.xl < p.xd2) | ~(p.xd2 < p.xd1) | ~(p.xd1 < p.xd)
                                     | ~(p.xd2 < p.xq1) | ~(p.xq1 <= p.xq)))
        if bad.size:
            raise ValueError(f"GENROU: need x_l < x''_d < x'_d < x_d and x''_q < x'_q <= x_q "
                             f"(machines {bad.tolist()})")
        self.H, self.D = p.H.copy(), p.D.copy()
        self.k_omega = OMEGA_S / (2.0 * self.H)
        # E_fd enters dE'_q/dt through 1/T'_d0, as for two-axis; not at all for a classical
        # unit, whose E' is constant whatever a controller's u asks (1/inf = 0)
        self.td0 = np.where(cls, np.inf, p.Td10)
        self.xdp = p.xd1.copy()
        self.gd1 = (p.xd2 - p.xl) / (p.xd1 - p.xl)
        self.gq1 = (p.xd2 - p.xl) / (p.xq1 - p.xl)  # x''_q = x''_d
        self.gd2 = (p.xd1 - p.xd2) / (p.xd1 - p.xl) ** 2
        self.gq2 = (p.xq1 - p.xd2) / (p.xq1 - p.xl) ** 2
        self.gqd = (p.xq - p.xl) / (p.xd - p.xl)
        self.sat_a, self.sat_b = quadratic_saturation(p.S10, p.S12)
        self.det = -(p.xd2 * p.xd2 + p.ra * p.ra)

    # -- saturation ----------------------------------------------------------------
    def _se(self, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """S_e(|ψ''|) and its slope."""
        a, b = self.sat_a, self.sat_b
        on = psi >= a
        over = np.where(on, psi - a, 0.0)
        psi_ = np.where(psi > 0.0, psi, 1.0)
        return b * over * over / psi_, np.where(on, b * over * (psi + a) / (psi_ * psi_), 0.0)

    # -- initialization --------------------------------------------------------------
    def initialize(self, v: np.ndarray, s_gen: np.ndarray) -> dict[str, np.ndarray]:
        """States, E_fd0 and τ_m0 at terminal phasors v and injections s_gen (ANDES's
        GENROU initialization, step by step)."""
        p = self.p
        i_t = np.conj(s_gen / v)
        zs = p.ra + 1j * p.xd2
        psi20 = i_t * zs + v
        psi_abs, psi_arg = np.abs(psi20), np.angle(psi20)
        # |ψ''|'s saturation (GENROU's); a GENSAL's unsaturated q-axis gives its δ
        se0 = np.where(self.salient, 0.0, self._se(psi_abs)[0])
        a_ = psi_abs * (1.0 + se0 * self.gqd)
        b_ = np.abs(i_t) * (p.xd2 - p.xq)
        ang = psi_arg - np.angle(i_t)
        delta = np.arctan(b_ * np.cos(ang) / (b_ * np.sin(ang) - a_)) + psi_arg
        rot = np.cos(delta) - 1j * np.sin(delta)
        psi_dq = psi20 * rot
        it_dq = np.conj(i_t * rot)
        psi2d, psi2q = psi_dq.real, -psi_dq.imag
        i_d, i_q = it_dq.imag, it_dq.real
        e1q = psi2d + (p.xd1 - p.xd2) * i_d  # in steady state whatever the saturation
        se_q = self._se(e1q)[0]  # a GENSAL's S_e(E'_q)
        vf0 = np.where(self.salient, (1.0 + se_q) * e1q + (p.xd - p.xd1) * i_d,
                       (se0 + 1.0) * psi2d + (p.xd - p.xd2) * i_d)
        vd = psi2q + p.xd2 * i_q - p.ra * i_d
        vq = psi2d - p.xd2 * i_d - p.ra * i_q
        tm0 = (vq + p.ra * i_q) * i_q + (vd + p.ra * i_d) * i_d
        e1d = i_q * (p.xq - p.xq1) - se0 * self.gqd * psi2q
        e2d = psi2d - (p.xd2 - p.xl) * i_d
        e2q = -i_q * (p.xl - p.xq) - se0 * self.gqd * psi2q
        return {"delta": delta, "ed_p": -e1d, "eq_p": e1q, "psi_kd": e2d, "psi_kq": e2q,
                "efd": vf0, "pm": tm0}

    # -- equations -------------------------------------------------------------------
    def point(self, delta, ed, eq, kd, kq, vr, vi, grad: bool = False) -> GenrouPoint:
        """Algebraic quantities (module docstring) at the states and terminal voltages."""
        p = self.p
        s, c = np.sin(delta), np.cos(delta)
        vd = vr * s - vi * c
        vq = vr * c + vi * s
        e1d = -ed
        k_d = self.gd2 * (p.xd1 - p.xl)
        psi2d = self.gd1 * eq + k_d * kd
        psi2q = self.gq1 * e1d + (1.0 - self.gq1) * kq
        a_d, a_q = psi2d - vq, psi2q - vd
        det = self.det
        i_d = (-p.xd2 * a_d - p.ra * a_q) / det
        i_q = (p.xd2 * a_q - p.ra * a_d) / det
        sal = self.salient
        psi = np.hypot(psi2d, psi2q)
        if self.any_salient:  # GENSAL: S_e(E'_q) E'_q
            se, dse = self._se(np.where(sal, eq, psi))
            sat_d = np.where(sal, eq, psi2d)  # the d-axis flux S_e multiplies
        else:
            se, dse = self._se(psi)
            sat_d = psi2d
        ifd = eq + (p.xd - p.xd1) * (self.gd1 * i_d - self.gd2 * kd + self.gd2 * eq) \
            + se * sat_d
        xaq = e1d + (p.xq - p.xq1) * (self.gq2 * e1d - self.gq2 * kq - self.gq1 * i_q) \
            + self.q_sat * se * psi2q * self.gqd
        pe = vd * i_d + vq * i_q
        pt = GenrouPoint(
            vd=vd, vq=vq, i_d=i_d, i_q=i_q, pe=pe, qe=vq * i_d - vd * i_q,
            te=pe + p.ra * (i_d * i_d + i_q * i_q), ir=i_d * s + i_q * c, ii=i_q * s - i_d * c,
            ifd=ifd, xaq=xaq, se=se)
        if not grad:
            return pt
        m, z = self.m, np.zeros
        g_vd, g_vq = z((N_IN, m)), z((N_IN, m))
        g_vd[D_DELTA], g_vd[D_VR], g_vd[D_VI] = vq, s, -c
        g_vq[D_DELTA], g_vq[D_VR], g_vq[D_VI] = -vd, c, s
        g_p2d, g_p2q = z((N_IN, m)), z((N_IN, m))
        g_p2d[D_EQ], g_p2d[D_KD] = self.gd1, k_d
        g_p2q[D_ED], g_p2q[D_KQ] = -self.gq1, 1.0 - self.gq1
        g_ad, g_aq = g_p2d - g_vq, g_p2q - g_vd
        g_id = (-p.xd2 * g_ad - p.ra * g_aq) / det
        g_iq = (p.xd2 * g_aq - p.ra * g_ad) / det
        psi_ = np.where(psi > 0.0, psi, 1.0)
        g_eq = z((N_IN, m))
        g_eq[D_EQ] = 1.0
        g_sat_d = np.where(sal, g_eq, g_p2d)
        g_se = dse * np.where(sal, g_eq, (psi2d * g_p2d + psi2q * g_p2q) / psi_)
        g_ifd = (p.xd - p.xd1) * self.gd1 * g_id + se * g_sat_d + sat_d * g_se
        g_ifd[D_EQ] += 1.0 + (p.xd - p.xd1) * self.gd2
        g_ifd[D_KD] -= (p.xd - p.xd1) * self.gd2
        g_xaq = -(p.xq - p.xq1) * self.gq1 * g_iq \
            + self.q_sat * self.gqd * (se * g_p2q + psi2q * g_se)
        g_xaq[D_ED] -= 1.0 + (p.xq - p.xq1) * self.gq2
        g_xaq[D_KQ] -= (p.xq - p.xq1) * self.gq2
        g_pe = vd * g_id + i_d * g_vd + vq * g_iq + i_q * g_vq
        g_te = g_pe + 2.0 * p.ra * (i_d * g_id + i_q * g_iq)
        g_ir = s * g_id + c * g_iq
        g_ii = s * g_iq - c * g_id
        g_ir[D_DELTA] += i_d * c - i_q * s
        g_ii[D_DELTA] += i_q * c + i_d * s
        # P_e, Q_e: the measurements' rows of the small-signal C (spm_sim.small_signal)
        g_qe = vq * g_id + i_d * g_vq - vd * g_iq - i_q * g_vd
        pt.grad = {"i_d": g_id, "i_q": g_iq, "te": g_te, "ir": g_ir, "ii": g_ii,
                   "ifd": g_ifd, "xaq": g_xaq, "pe": g_pe, "qe": g_qe}
        return pt

    def derivatives(self, pt: GenrouPoint, omega, ed, eq, kd, kq, efd, pm
                    ) -> tuple[np.ndarray, ...]:
        """d/dt of (δ, ω, E'_d, E'_q, ψ_kd, ψ_kq)."""
        p = self.p
        d_omega = self.k_omega * (pm - pt.te - self.D * omega / OMEGA_S)
        d_ed = pt.xaq / p.Tq10  # E'_d = -e'_d
        d_eq = (efd - pt.ifd) / self.td0  # a classical unit's 0 (its X_ad I_fd = E'_q)
        d_kd = self.dampers * (-kd + eq - (p.xd1 - p.xl) * pt.i_d) / p.Td20
        d_kq = self.dampers * (-kq - ed + (p.xq1 - p.xl) * pt.i_q) / p.Tq20
        return omega, d_omega, d_ed, d_eq, d_kd, d_kq

    def state_gradients(self, pt: GenrouPoint) -> dict[str, np.ndarray]:
        """Gradients (7, m) of the derivatives of ω, E'_d, E'_q, ψ_kd, ψ_kq w.r.t. the
        inputs of `point` (E_fd, τ_m and ω enter linearly: the caller adds them)."""
        p, g = self.p, pt.grad
        assert g is not None, "point(..., grad=True) first"
        g_kd = -(p.xd1 - p.xl) * g["i_d"]
        g_kd[D_KD] -= 1.0
        g_kd[D_EQ] += 1.0
        g_kq = (p.xq1 - p.xl) * g["i_q"]
        g_kq[D_KQ] -= 1.0
        g_kq[D_ED] -= 1.0
        return {"omega": -self.k_omega * g["te"], "ed": g["xaq"] / p.Tq10,
                "eq": -g["ifd"] / self.td0, "kd": self.dampers * g_kd / p.Td20,
                "kq": self.dampers * g_kq / p.Tq20}
