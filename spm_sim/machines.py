"""Fourth-order two-axis synchronous machines (paper eq. (1)), vectorized over machines.

Conventions (docs/design.md): the paper's d-axis, V_d = -V_t sin(δ-θ), V_q = V_t cos(δ-θ)
(Sauer-Pai's d-axis flipped, so E'_d flips with it); stator resistance 0. With the bus
voltage V = V_r + jV_i in the synchronous frame:
    V_d = V_i cos δ - V_r sin δ,   V_q = V_r cos δ + V_i sin δ
    I_d = (E'_q - V_q)/x'_d  (Sauer-Pai d-axis current, > 0 when the machine exports Q)
    I_q = (E'_d - V_d)/x'_q
    P_e = -V_d I_d + V_q I_q      (= paper eq. (1) P_e, with x'_dq = x'_d - x'_q)
    Q_e =  V_q I_d + V_d I_q      (= paper eq. (1) Q_e)
    network injection: I_r = I_d sin δ + I_q cos δ, I_i = -I_d cos δ + I_q sin δ
    T'_q0 dE'_d/dt = (x_q - x'_q)/x'_q V_d - x_q/x'_q E'_d
    T'_d0 dE'_q/dt = (x_d - x'_d)/x'_d V_q - x_d/x'_d E'_q + E_fd
    dδ/dt = ω,  dω/dt = ω_s/(2H) (P_m - P_e - D ω/ω_s)
Field current on the air-gap-line base: I_fd = E'_q + (x_d - x'_d) I_d (= E_fd in steady state).
The classical model is the same equations with x'_q = x'_d and E'_d, E'_q held constant.
(P. W. Sauer, M. A. Pai, "Power System Dynamics and Stability", 1998, Sec. 7.1, two-axis model.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spm_sim.dynamics import MachineData
from spm_sim.units import OMEGA_S


@dataclass
class MachineInit:
    delta: np.ndarray
    ed_p: np.ndarray
    eq_p: np.ndarray
    efd: np.ndarray
    pm: np.ndarray
    extra: np.ndarray | None = None  # states after the 4m block (GENROU: ψ_kd, then ψ_kq)


@dataclass
class StatorQuantities:
    """Everything the equations need at one point, per machine."""

    s: np.ndarray
    c: np.ndarray
    vd: np.ndarray
    vq: np.ndarray
    i_d: np.ndarray
    i_q: np.ndarray
    pe: np.ndarray
    qe: np.ndarray
    ir: np.ndarray
    ii: np.ndarray


class MachineBank:
    """Machine parameters (system base) and the vectorized two-axis equations."""

    def __init__(self, data: MachineData, bus_rows: np.ndarray, classical: bool = False):
        self.data = data
        self.m = len(data)
        self.bus_rows = np.asarray(bus_rows, dtype=int)
        self.classical = classical
        self.xd = data.xd.copy()
        self.xq = data.xq.copy()
        self.xdp = data.xd_p.copy()
        # classical: constant E' behind x'_d (ANDES GENCLS), so no transient saliency
        self.xqp = data.xd_p.copy() if classical else data.xq_p.copy()
        self.td0 = data.Td0_p.copy()
        self.tq0 = data.Tq0_p.copy()
        self.H = data.H.copy()
        self.D = data.D.copy()
        self.k_omega = OMEGA_S / (2.0 * self.H)

    # -- initialization -------------------------------------------------------------
    def initialize(self, v: np.ndarray, s_gen: np.ndarray) -> MachineInit:
        """States from the terminal voltage phasors v and the injections s_gen = P + jQ."""
        i = np.conj(s_gen / v)
        x_axis = self.xdp if self.classical else self.xq
        e = v + 1j * x_axis * i  # classical: E' behind x'_d; two-axis: E_Q locates the q-axis
        theta = np.angle(v)
        delta = theta + np.angle(e / v)  # the same 2π branch as the bus angle
        s, c = np.sin(delta), np.cos(delta)
        vq = v.real * c + v.imag * s
        i_d = i.real * s - i.imag * c  # Sauer-Pai d-axis current
        i_q = i.real * c + i.imag * s
        if self.classical:
            ed_p = np.zeros(self.m)
            eq_p = np.abs(e)
        else:
            ed_p = -(self.xq - self.xqp) * i_q  # paper's sign of E'_d
            eq_p = vq + self.xdp * i_d
        efd = eq_p + (self.xd - self.xdp) * i_d
        return MachineInit(delta=delta, ed_p=ed_p, eq_p=eq_p, efd=efd, pm=s_gen.real.copy())

    # -- equations ----------------------------------------------------------------------
    def stator(self, delta: np.ndarray, ed_p: np.ndarray, eq_p: np.ndarray,
               vr: np.ndarray, vi: np.ndarray) -> StatorQuantities:
        s, c = np.sin(delta), np.cos(delta)
        vd = vi * c - vr * s
        vq = vr * c + vi * s
        i_d = (eq_p - vq) / self.xdp
        i_q = (ed_p - vd) / self.xqp
        return StatorQuantities(
            s=s, c=c, vd=vd, vq=vq, i_d=i_d, i_q=i_q,
            pe=vq * i_q - vd * i_d, qe=vq * i_d + vd * i_q,
            ir=i_d * s + i_q * c, ii=i_q * s - i_d * c)

    def field_current(self, st: StatorQuantities, eq_p: np.ndarray) -> np.ndarray:
        return eq_p + (self.xd - self.xdp) * st.i_d

    def derivatives(self, st: StatorQuantities, omega: np.ndarray, ed_p: np.ndarray,
                    eq_p: np.ndarray, efd: np.ndarray, pm: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        d_delta = omega
        d_omega = self.k_omega * (pm - st.pe - self.D * omega / OMEGA_S)
        if self.classical:
            zero = np.zeros(self.m)
            return d_delta, d_omega, zero, zero.copy()
        d_ed = ((self.xq - self.xqp) * st.vd - self.xq * ed_p) / (self.xqp * self.tq0)
        d_eq = ((self.xd - self.xdp) * st.vq - self.xd * eq_p + self.xdp * efd) / (
            self.xdp * self.td0)
        return d_delta, d_omega, d_ed, d_eq

    def partials(self, st: StatorQuantities) -> dict[str, np.ndarray]:
        """Partial derivatives per machine, keyed 'y_x' = dy/dx (x in delta, ed, eq, vr, vi)."""
        s, c, vd, vq, i_d, i_q = st.s, st.c, st.vd, st.vq, st.i_d, st.i_q
        xdp, xqp = self.xdp, self.xqp
        # dV_d, dV_q w.r.t. δ, V_r, V_i
        vd_dl, vq_dl = -vq, vd
        vd_vr, vd_vi, vq_vr, vq_vi = -s, c, c, s
        pe_vd = -i_d - vq / xqp
        pe_vq = vd / xdp + i_q
        qe_vd = i_q - vd / xqp
        qe_vq = i_d - vq / xdp
        id_dl = -vq_dl / xdp
        iq_dl = -vd_dl / xqp
        p = {
            "pe_delta": pe_vd * vd_dl + pe_vq * vq_dl,
            "pe_ed": vq / xqp,
            "pe_eq": -vd / xdp,
            "pe_vr": pe_vd * vd_vr + pe_vq * vq_vr,
            "pe_vi": pe_vd * vd_vi + pe_vq * vq_vi,
            "qe_delta": qe_vd * vd_dl + qe_vq * vq_dl,
            "qe_ed": vd / xqp,
            "qe_eq": vq / xdp,
            "qe_vr": qe_vd * vd_vr + qe_vq * vq_vr,
            "qe_vi": qe_vd * vd_vi + qe_vq * vq_vi,
            "vd_delta": vd_dl, "vq_delta": vq_dl,
            "vd_vr": vd_vr, "vd_vi": vd_vi, "vq_vr": vq_vr, "vq_vi": vq_vi,
            "ir_delta": i_d * c - i_q * s + s * id_dl + c * iq_dl,
            "ii_delta": i_d * s + i_q * c - c * id_dl + s * iq_dl,
            "ir_ed": c / xqp, "ir_eq": s / xdp,
            "ii_ed": s / xqp, "ii_eq": -c / xdp,
            "ir_vr": s * c * (1.0 / xqp - 1.0 / xdp),
            "ir_vi": -(s * s) / xdp - (c * c) / xqp,
            "ii_vr": (c * c) / xdp + (s * s) / xqp,
            "ii_vi": s * c * (1.0 / xdp - 1.0 / xqp),
            "id_delta": id_dl, "id_vr": -vq_vr / xdp, "id_vi": -vq_vi / xdp,
        }
        return p
