"""The structure-preserving DAE: machines + exciters (states x) and the network current
balance in rectangular coordinates (algebraic y = [V_r; V_i] of every bus).

    x = [δ (m), ω (m), E'_d (m), E'_q (m), [ψ_kd (m), ψ_kq (m)], exciter states (stacked
         per bank), governor states (stacked per bank), stabilizer states (per bank)]
(ψ_kd, ψ_kq: GENROU's damper fluxes, spm_sim.genrou, present with that machine bank only.)
    g(x, y) = Y V - C I_gen(x, V) + I_load,nonlinear(V) = 0      (2N real equations)
with Y the lossy Π-model Ybus incl. constant-impedance loads and fault shunts, in real form
[[G, -B], [B, G]]. Residual and Jacobian are assembled vectorized over machines; the
Jacobian's sparsity pattern is fixed between network changes.

Exciter input hook: every exciter bank takes u = the controller's u plus the unit's
stabilizer output V_SS (spm_sim.stabilizers; 0 without one) at its summing junction
(``exciter_inputs``), and the bank's df/du (the third matrix of its ``jacobian``) carries
V_SS's dependence on the stabilizer's states, ω and τ_e into the Jacobian. A bank needs
nothing else to take a stabilizer.

A tripped unit (trip(j), the gen_trip event: its breaker open) has zero stator current, so it
drops out of C I_gen, and all its states (δ, ω, E'_d, E'_q, its exciter's, governor's and
stabilizer's) are frozen: their rows read dx/dt = 0 (Jacobian rows zero, so the trapezoid's
iteration matrix has an identity row there). Its outputs: P_e = Q_e = 0, I_fd = E'_q (no
stator current), E_fd held at its value at the trip; V_t and θ_t are those of the bus it was
connected to (the network side of its open breaker).

Longer than 500 lines because the residual and the Jacobian walk the same banks (machines,
exciters with and without stator inputs, governors, stabilizers) with one column
bookkeeping of the machines' gradients; the banks' own equations live in their modules.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from spm_sim.exciters import ExciterBank
from spm_sim.genrou import D_DELTA, D_ED, D_EQ, D_KD, D_KQ, D_VI, D_VR, GenrouBank
from spm_sim.governors import Ieeeg1Bank, Tgov1Bank
from spm_sim.interface import MachineId
from spm_sim.loads import LoadModel
from spm_sim.machines import MachineBank, StatorQuantities
from spm_sim.network import real_current_matrix
from spm_sim.stabilizers import StabilizerBank
from spm_sim.units import OMEGA_S

# Where u enters and what drives E_fd (scenario key exciter_input):
#   avr_summing    every unit's IEEE exciter, u at its summing junction (the paper's Remark 4)
#   direct_efd     E_fd = E_fd0 + u on every unit, no exciter (the paper's eqs. 1-17)
#   controller_es  the paper's Table I: a unit's excitation system is its controller
#                  (E_fd = E_fd0 + u) where it has one (aec, rnc), its IEEE exciter where not
#   none           E_fd = E_fd0, u ignored
EXCITER_INPUTS = ("avr_summing", "direct_efd", "controller_es", "none")
WITH_EXCITERS = ("avr_summing", "controller_es")  # modes in which exciter banks take part


@dataclass
class ExciterGroup:
    """One ExciterBank (spm_sim.exciters) and the machines it drives."""

    bank: ExciterBank
    units: np.ndarray  # machine indices (0-based), in bank order
    offset: int = 0  # first state index in x


@dataclass
class GovernorGroup:
    """One governor bank (spm_sim.governors) and the machines whose τ_m it gives."""

    bank: Tgov1Bank | Ieeeg1Bank
    units: np.ndarray  # machine indices (0-based), in bank order
    offset: int = 0


@dataclass
class StabilizerGroup:
    """One stabilizer bank (spm_sim.stabilizers) and the machines whose exciter its V_SS
    feeds."""

    bank: StabilizerBank
    units: np.ndarray  # machine indices (0-based), in bank order
    offset: int = 0


class SPMModel:
    """Residual f, g and Jacobian of the whole DAE (spm_sim.dae.DAEModel)."""

    def __init__(self, machines: MachineBank, n_bus: int, ybus: sp.spmatrix, loads: LoadModel,
                 exciter_input: str, efd0: np.ndarray, pm: np.ndarray,
                 groups: list[ExciterGroup],
                 governors: list[GovernorGroup] | None = None,
                 stabilizers: list[StabilizerGroup] | None = None):
        if exciter_input not in EXCITER_INPUTS:
            raise ValueError(f"exciter_input '{exciter_input}' not one of {EXCITER_INPUTS}")
        self.mach = machines
        m = machines.m
        self.m = m
        self.n_bus = n_bus
        self.loads = loads
        self.exciter_input = exciter_input
        self.efd0 = efd0.copy()
        self.pm = pm.copy()
        self.u = np.zeros(m)
        self.groups = groups if exciter_input in WITH_EXCITERS and not machines.classical else []
        self.genrou = isinstance(machines, GenrouBank)
        off = (4 + (machines.n_extra_per_machine if self.genrou else 0)) * m
        for grp in self.groups:
            grp.offset = off
            off += int(grp.bank.n_states)
        self.governors = list(governors or [])
        for gov in self.governors:
            gov.offset = off
            off += int(gov.bank.n_states)
        # a stabilizer only acts through an exciter bank (none in the modes without them)
        self.stabilizers = list(stabilizers or []) if self.groups and self.genrou else []
        for stab in self.stabilizers:
            stab.offset = off
            off += int(stab.bank.n_states)
        self.nx = off
        # per state: limits by the trapezoid target (spm_sim.dae), for the banks that never
        # freeze their derivatives (the dyr models, ANDES's AntiWindup)
        target = np.zeros(off, dtype=bool)
        for grp in self.groups:
            if not grp.bank.freeze_at_limits:
                target[grp.offset: grp.offset + grp.bank.n_states] = True
        for gov in self.governors:
            target[gov.offset: gov.offset + gov.bank.n_states] = True
        self.limit_by_target = target if target.any() else None
        self.ny = 2 * n_bus
        self.has_bank = np.zeros(m, dtype=bool)
        for grp in self.groups:
            self.has_bank[grp.units] = True
        self.bus = machines.bus_rows
        self.online = np.ones(m, dtype=bool)  # False: tripped (trip)
        self._on = np.ones(m)  # online as 0/1 weights of the injections
        self._frozen = np.zeros(self.nx, dtype=bool)  # states of tripped units
        self._efd_held = np.zeros(m)  # E_fd of a tripped unit at its trip
        self._arange_m = np.arange(m)
        self._arange_n = np.arange(self.nx + self.ny)
        self._pattern: tuple | None = None
        self.set_network(ybus)

    # -- network -----------------------------------------------------------------------
    def set_network(self, ybus: sp.spmatrix) -> None:
        """New Ybus (events): the constant part of the current balance."""
        self.ymat = real_current_matrix(ybus)
        coo = self.ymat.tocoo()
        self._y_rows = coo.row + self.nx
        self._y_cols = coo.col + self.nx
        self._y_vals = coo.data
        self._pattern = None

    def trip(self, j: int, x: np.ndarray, y: np.ndarray | None = None) -> None:
        """Open unit j's (0-based) breaker at the state x (and y, which an exciter whose E_FD
        reads the stator needs): no current into the network from now on, its states
        (machine and exciter) frozen where they are."""
        if not self.online[j]:
            raise ValueError(f"{MachineId.from_position(j).name} is already tripped")
        self._efd_held[j] = self.efd(x, y)[j]
        self.online[j] = False
        self._on[j] = 0.0
        m = self.m
        self._frozen[[j, m + j, 2 * m + j, 3 * m + j]] = True
        if self.genrou:
            self._frozen[[4 * m + j, 5 * m + j]] = True
        for gov in [*self.governors, *self.stabilizers]:
            k = np.flatnonzero(gov.units == j)
            if len(k):
                self._frozen[gov.offset + gov.bank.unit_states(int(k[0]))] = True
        for grp in self.groups:
            k = np.flatnonzero(grp.units == j)
            if len(k):
                lo, hi = grp.bank.state_offsets[k[0]], grp.bank.state_offsets[k[0] + 1]
                self._frozen[grp.offset + lo: grp.offset + hi] = True

    @property
    def frozen_states(self) -> np.ndarray:
        """Per state of x: it belongs to a tripped unit (held constant)."""
        return self._frozen

    # -- helpers ------------------------------------------------------------------------
    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        m = self.m
        return x[:m], x[m:2 * m], x[2 * m:3 * m], x[3 * m:4 * m]

    def terminal(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return y[: self.n_bus][self.bus], y[self.n_bus:][self.bus]

    def stator(self, x: np.ndarray, y: np.ndarray) -> StatorQuantities:
        vr, vi = self.terminal(y)
        return self._stator(x, vr, vi)

    def _stator(self, x: np.ndarray, vr, vi, grad: bool = False) -> StatorQuantities:
        """The machines' stator quantities, zero current for tripped units (GENROU: its
        GenrouPoint, with the same names)."""
        delta, _, ed, eq = self.split(x)
        if self.genrou:
            m = self.m
            st = self.mach.point(delta, ed, eq, x[4 * m:5 * m], x[5 * m:6 * m], vr, vi, grad)
        else:
            st = self.mach.stator(delta, ed, eq, vr, vi)
        if not self.online.all():
            on = self._on
            for name in ("i_d", "i_q", "pe", "qe", "ir", "ii", "te"):
                if hasattr(st, name):
                    setattr(st, name, getattr(st, name) * on)
        return st

    def field_current(self, st, x: np.ndarray) -> np.ndarray:
        """I_fd on the air-gap-line base (GENROU: X_ad I_fd)."""
        return st.ifd if self.genrou else self.mach.field_current(st, x[3 * self.m:4 * self.m])

    def field_current_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """I_fd of every unit at (x, y) (what the exciters' K_C I_FD terms and limits read)."""
        return self.field_current(self.stator(x, y), x)

    def mechanical(self, x: np.ndarray) -> np.ndarray:
        """τ_m (= P_m at synchronous speed) per machine: the governor's where it has one."""
        if not self.governors:
            return self.pm
        pm = self.pm.copy()
        omega = x[self.m:2 * self.m]
        for gov in self.governors:
            sl = slice(gov.offset, gov.offset + gov.bank.n_states)
            pm[gov.units] = gov.bank.torque(x[sl], omega[gov.units])
        return pm

    def stator_inputs(self, st, x: np.ndarray, y: np.ndarray, units: np.ndarray
                      ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """(I_fd, (V_r, V_i, I_r, I_i)) of the given units: what a ``stator_input`` exciter
        bank (ESST3A's compound source) reads besides V_T."""
        vr, vi = self.terminal(y)
        ifd = self.field_current(st, x)
        return ifd[units], (vr[units], vi[units], st.ir[units], st.ii[units])

    def stabilizer_output(self, x: np.ndarray, st) -> tuple[np.ndarray, list[np.ndarray]]:
        """V_SS per machine (0 without a stabilizer) at x and the stator point st, and per
        stabilizer group the slope of its output limit."""
        vss = np.zeros(self.m)
        slopes = []
        omega = x[self.m:2 * self.m]
        for stab in self.stabilizers:
            u_ = stab.units
            xs = x[stab.offset: stab.offset + stab.bank.n_states]
            vss[u_], slope = stab.bank.output(xs, omega[u_], st.te[u_])
            slopes.append(slope)
        return vss, slopes

    def exciter_inputs(self, x: np.ndarray, st) -> np.ndarray:
        """Every unit's exciter input u at its summing junction: the controller's u plus
        its stabilizer's V_SS (module docstring)."""
        if not self.stabilizers:
            return self.u
        return self.u + self.stabilizer_output(x, st)[0]

    def efd(self, x: np.ndarray, y: np.ndarray | None = None, st=None) -> np.ndarray:
        """E_fd per machine; y (and the stator at (x, y), when at hand) for the exciter banks
        whose E_FD reads the stator."""
        if self.exciter_input == "none" or self.mach.classical:
            return self.efd0.copy()
        efd = self.efd0 + self.u
        for grp in self.groups:
            xs = x[grp.offset: grp.offset + grp.bank.n_states]
            if getattr(grp.bank, "stator_input", False):
                if y is None:
                    raise ValueError(f"{grp.bank.KIND}: E_fd needs the network voltages y")
                st = self.stator(x, y) if st is None else st
                ifd_u, stator = self.stator_inputs(st, x, y, grp.units)
                efd[grp.units] = grp.bank.efd(xs, ifd_u, stator)
            else:
                efd[grp.units] = grp.bank.efd(xs)
            if grp.bank.speed_output:  # E_fd = ω(pu) times the bank's
                efd[grp.units] *= 1.0 + x[self.m + grp.units] / OMEGA_S
        if not self.online.all():
            efd = np.where(self.online, efd, self._efd_held)
        return efd

    # -- DAE ----------------------------------------------------------------------------
    def residual(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, nb = self.m, self.n_bus
        _, omega, ed, eq = self.split(x)
        vr_all, vi_all = y[:nb], y[nb:]
        vr, vi = vr_all[self.bus], vi_all[self.bus]
        st = self._stator(x, vr, vi)
        efd = self.efd(x, y, st)
        f = np.empty(self.nx)
        if self.genrou:
            f[:6 * m] = np.concatenate(self.mach.derivatives(
                st, omega, ed, eq, x[4 * m:5 * m], x[5 * m:6 * m], efd, self.mechanical(x)))
        else:
            f[:m], f[m:2 * m], f[2 * m:3 * m], f[3 * m:4 * m] = self.mach.derivatives(
                st, omega, ed, eq, efd, self.mechanical(x))
        for gov in self.governors:
            sl = slice(gov.offset, gov.offset + gov.bank.n_states)
            f[sl] = gov.bank.derivatives(x[sl], omega[gov.units])
        for stab in self.stabilizers:
            sl = slice(stab.offset, stab.offset + stab.bank.n_states)
            f[sl] = stab.bank.derivatives(x[sl], omega[stab.units], st.te[stab.units])
        if self.groups:
            vt = np.sqrt(vr * vr + vi * vi)
            ifd = self.field_current(st, x)
            u_in = self.exciter_inputs(x, st)
            for grp in self.groups:
                sl = slice(grp.offset, grp.offset + grp.bank.n_states)
                u_ = grp.units
                if getattr(grp.bank, "stator_input", False):
                    kw = {"stator": self.stator_inputs(st, x, y, u_)[1]}
                else:
                    kw = {}
                f[sl] = grp.bank.derivatives(x[sl], vt[u_], u_in[u_], ifd[u_], **kw)
        if not self.online.all():
            f[self._frozen] = 0.0
        g = self.ymat @ y
        g[:nb] -= np.bincount(self.bus, weights=st.ir, minlength=nb)
        g[nb:] -= np.bincount(self.bus, weights=st.ii, minlength=nb)
        if self.loads.has_nonlinear:
            b = self.loads.nl_buses
            ir, ii, *_ = self.loads.currents(vr_all[b], vi_all[b])
            g[b] += ir
            g[nb + b] += ii
        return f, g

    def jacobian(self, x: np.ndarray, y: np.ndarray) -> sp.csc_matrix:
        """d[f; g]/d[x; y] as CSC with a fixed pattern (explicit diagonal on every row) while
        the network is unchanged; values are summed into the pattern through a cached map."""
        rows, cols, vals = self._jacobian_triplets(x, y)
        pat = self._pattern
        if pat is None or len(pat[0]) != len(rows) or not (
                np.array_equal(pat[0], rows) and np.array_equal(pat[1], cols)):
            pat = self._build_pattern(rows, cols)
        n = self.nx + self.ny
        data = np.bincount(pat[2], weights=vals, minlength=len(pat[3]))
        return sp.csc_matrix((data, pat[3], pat[4]), shape=(n, n))

    def _build_pattern(self, rows: np.ndarray, cols: np.ndarray) -> tuple:
        n = self.nx + self.ny
        key = cols.astype(np.int64) * n + rows
        uniq, inv = np.unique(key, return_inverse=True)
        indices = (uniq % n).astype(np.int32)
        indptr = np.zeros(n + 1, dtype=np.int32)
        np.cumsum(np.bincount((uniq // n).astype(np.int64), minlength=n), out=indptr[1:])
        self._pattern = (rows.copy(), cols.copy(), inv, indices, indptr)
        return self._pattern

    def _jacobian_triplets(self, x: np.ndarray, y: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m, nb, nx = self.m, self.n_bus, self.nx
        mach = self.mach
        delta, _, ed, eq = self.split(x)
        vr_all, vi_all = y[:nb], y[nb:]
        vr, vi = vr_all[self.bus], vi_all[self.bus]
        if self.genrou:
            st = mach.point(delta, ed, eq, x[4 * m:5 * m], x[5 * m:6 * m], vr, vi, grad=True)
            p = {}
        else:
            st = mach.stator(delta, ed, eq, vr, vi)
            p = mach.partials(st)
        j = self._arange_m
        i_dl, i_om, i_ed, i_eq = j, j + m, j + 2 * m, j + 3 * m
        c_vr = nx + self.bus
        c_vi = nx + nb + self.bus
        n = nx + self.ny
        rows: list[np.ndarray] = [self._arange_n]  # explicit diagonal (zeros) on every row
        cols: list[np.ndarray] = [self._arange_n]
        vals: list[np.ndarray] = [np.zeros(n)]

        def add(r: np.ndarray, c: np.ndarray, v: np.ndarray) -> None:
            rows.append(r)
            cols.append(c)
            vals.append(v)

        add(i_dl, i_om, np.ones(m))
        k = mach.k_omega
        add(i_om, i_om, -k * mach.D / OMEGA_S)
        if self.genrou:
            self._genrou_rows(st, add, c_vr, c_vi)
        else:
            for col, key in ((i_dl, "pe_delta"), (i_ed, "pe_ed"), (i_eq, "pe_eq"),
                             (c_vr, "pe_vr"), (c_vi, "pe_vi")):
                add(i_om, col, -k * p[key])
        for gov in self.governors:
            self._governor_rows(gov, x, add)
        if not mach.classical and not self.genrou:
            a_d = (mach.xq - mach.xqp) / (mach.xqp * mach.tq0)
            add(i_ed, i_ed, -mach.xq / (mach.xqp * mach.tq0))
            for col, key in ((i_dl, "vd_delta"), (c_vr, "vd_vr"), (c_vi, "vd_vi")):
                add(i_ed, col, a_d * p[key])
            a_q = (mach.xd - mach.xdp) / (mach.xdp * mach.td0)
            add(i_eq, i_eq, -mach.xd / (mach.xdp * mach.td0))
            for col, key in ((i_dl, "vq_delta"), (c_vr, "vq_vr"), (c_vi, "vq_vi")):
                add(i_eq, col, a_q * p[key])
        dvss = self._stabilizer_rows(x, st, add, c_vr, c_vi) if self.stabilizers else None
        if self.groups:
            vt = np.sqrt(vr * vr + vi * vi)
            ifd = self.field_current(st, x)
            u_in = self.exciter_inputs(x, st)
            for grp in self.groups:
                bank = grp.bank
                u_ = grp.units
                xs = x[grp.offset: grp.offset + bank.n_states]
                defd_dx = bank.defd_dx
                if getattr(bank, "stator_input", False):
                    stator = (vr[u_], vi[u_], st.ir[u_], st.ii[u_])
                    dfdx, dfdvt, dfdu = bank.jacobian(xs, vt[u_], u_in[u_], ifd[u_], stator)
                    defd_dx = self._stator_input_rows(grp, xs, st, stator, vt, ifd, u_in,
                                                      add, c_vr, c_vi)
                else:
                    dfdx, dfdvt, dfdu = bank.jacobian(xs, vt[u_], u_in[u_], ifd[u_])
                if dvss is not None:  # u = u_controller + V_SS(x, y)
                    r, c, v = _triplets(sp.csr_matrix(dfdu) @ dvss[u_])
                    add(r + grp.offset, c, v)
                r, c, v = _triplets(dfdx)
                add(r + grp.offset, c + grp.offset, v)
                r, c, v = _triplets(dfdvt)
                unit = u_[c]
                add(r + grp.offset, c_vr[unit], v * vr[unit] / vt[unit])
                add(r + grp.offset, c_vi[unit], v * vi[unit] / vt[unit])
                r, c, v = _triplets(defd_dx)
                unit = u_[r]
                if bank.speed_output:  # E_fd = (1 + ω/ω_s) E_FD(bank)
                    add(i_eq[unit], i_om[unit], bank.efd(xs)[r] / (OMEGA_S * mach.td0[unit]))
                    v = v * (1.0 + x[i_om[unit]] / OMEGA_S)
                add(i_eq[unit], c + grp.offset, v / mach.td0[unit])
        # network rows: g = Y V - C I_gen + I_load
        r_re = nx + self.bus
        r_im = nx + nb + self.bus
        on = self._on  # a tripped unit injects nothing
        if self.genrou:
            g = st.grad
            for i_in, col in enumerate(self._genrou_columns(c_vr, c_vi)):
                add(r_re, col, -g["ir"][i_in] * on)
                add(r_im, col, -g["ii"][i_in] * on)
        else:
            for col, kr, ki in ((i_dl, "ir_delta", "ii_delta"), (i_ed, "ir_ed", "ii_ed"),
                                (i_eq, "ir_eq", "ii_eq"), (c_vr, "ir_vr", "ii_vr"),
                                (c_vi, "ir_vi", "ii_vi")):
                add(r_re, col, -p[kr] * on)
                add(r_im, col, -p[ki] * on)
        add(self._y_rows, self._y_cols, self._y_vals)
        if self.loads.has_nonlinear:
            b = self.loads.nl_buses
            _, _, drr, dri, dir_, dii = self.loads.currents(vr_all[b], vi_all[b])
            add(nx + b, nx + b, drr)
            add(nx + b, nx + nb + b, dri)
            add(nx + nb + b, nx + b, dir_)
            add(nx + nb + b, nx + nb + b, dii)
        rows_, cols_, vals_ = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        if not self.online.all():  # frozen states: dx/dt = 0 whatever x and y
            vals_[self._frozen[np.minimum(rows_, nx - 1)] & (rows_ < nx)] = 0.0
        return rows_, cols_, vals_

    def _stator_input_rows(self, grp: ExciterGroup, xs: np.ndarray, st, stator, vt, ifd,
                           u_in: np.ndarray, add, c_vr: np.ndarray, c_vi: np.ndarray
                           ) -> sp.csr_matrix:
        """A ``stator_input`` bank's slopes w.r.t. V_r, V_i, I_r, I_i and I_fd, chained
        through the machine's gradients to the columns of its states and terminal voltages,
        for the bank's rows and its E_FD in the machines' E'_q rows; dE_FD/dx returned."""
        if not self.genrou:
            raise ValueError(f"{grp.bank.KIND} reads the stator current: GENROU machines only")
        bank, u_ = grp.bank, grp.units
        sens = bank.input_jacobian(xs, vt[u_], u_in[u_], ifd[u_], stator)
        cols = self._genrou_columns(c_vr, c_vi)
        grads = {"vr": {D_VR: 1.0}, "vi": {D_VI: 1.0},
                 **{q: dict(enumerate(st.grad[k])) for q, k in
                    (("ir", "ir"), ("ii", "ii"), ("ifd", "ifd"))}}
        i_eq = 3 * self.m + u_
        td0 = self.mach.td0[u_]
        for name, grad in grads.items():
            r, c, v = _triplets(sens["f"][name])
            unit = u_[c]
            d_efd = sens["efd"][name]
            for k, dq in grad.items():
                dq_all = np.broadcast_to(dq, (self.m,))
                add(r + grp.offset, cols[k][unit], v * dq_all[unit])
                add(i_eq, cols[k][u_], d_efd * dq_all[u_] / td0)
        return sens["efd_x"]

    def _genrou_columns(self, c_vr: np.ndarray, c_vi: np.ndarray) -> list[np.ndarray]:
        """The columns of x and y of GENROU's gradient rows D_DELTA ... D_VI."""
        j, m = self._arange_m, self.m
        cols = {D_DELTA: j, D_ED: j + 2 * m, D_EQ: j + 3 * m, D_KD: j + 4 * m,
                D_KQ: j + 5 * m, D_VR: c_vr, D_VI: c_vi}
        return [cols[i] for i in range(len(cols))]

    def _genrou_rows(self, st, add, c_vr: np.ndarray, c_vi: np.ndarray) -> None:
        """Rows of ω, E'_d, E'_q, ψ_kd, ψ_kq of GENROU machines (spm_sim.genrou)."""
        j, m = self._arange_m, self.m
        grads = self.mach.state_gradients(st)
        cols = self._genrou_columns(c_vr, c_vi)
        for name, row in (("omega", j + m), ("ed", j + 2 * m), ("eq", j + 3 * m),
                          ("kd", j + 4 * m), ("kq", j + 5 * m)):
            for i_in, col in enumerate(cols):
                add(row, col, grads[name][i_in])

    def _governor_rows(self, gov: GovernorGroup, x: np.ndarray, add) -> None:
        """A governor bank's rows, and its τ_m in the machines' ω rows."""
        m, u_, off = self.m, gov.units, gov.offset
        i_om = m + u_
        d = gov.bank.jacobian_triplets(x[off: off + gov.bank.n_states], x[i_om])
        add(d.fx[0] + off, d.fx[1] + off, d.fx[2])
        add(d.fw[0] + off, i_om[d.fw[1]], d.fw[2])
        k = self.mach.k_omega[u_]
        add(i_om[d.tx[0]], d.tx[1] + off, k[d.tx[0]] * d.tx[2])
        add(i_om, i_om, k * d.tw)

    def _stabilizer_rows(self, x: np.ndarray, st, add, c_vr: np.ndarray, c_vi: np.ndarray
                         ) -> sp.csr_matrix:
        """The stabilizer banks' rows; returns dV_SS/d[x; y] (m × (nx + ny), a fixed
        pattern) for the exciter rows. τ_e's gradient: GENROU's (st.grad["te"])."""
        m = self.m
        te_cols = self._genrou_columns(c_vr, c_vi)
        g_te = st.grad["te"]
        slopes = self.stabilizer_output(x, st)[1]
        rows, cols, vals = [], [], []
        for stab, slope in zip(self.stabilizers, slopes, strict=True):
            b, u_, off = stab.bank, stab.units, stab.offset
            r, c, v = _triplets(b.A)
            add(r + off, c + off, v)
            s_units = u_[b.unit_of]  # the machine of each stabilizer state
            i_s = off + np.arange(b.n_states)
            add(i_s, m + s_units, b.b_omega)
            for i_in, col in enumerate(te_cols):
                add(i_s, col[s_units], b.b_te * g_te[i_in][s_units])
            # V_SS = slope (C x + d_ω ω + d_τ τ_e)
            rows += [s_units, u_]
            cols += [i_s, m + u_]
            vals += [slope[b.unit_of] * b.c, slope * b.d[:, 0]]
            for i_in, col in enumerate(te_cols):
                rows.append(u_)
                cols.append(col[u_])
                vals.append(slope * b.d[:, 1] * g_te[i_in][u_])
        n = self.nx + self.ny
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                     np.concatenate(cols))), shape=(m, n))

    def begin_step(self, x: np.ndarray, y: np.ndarray) -> None:
        """The exciter and governor banks' non-windup limits at the start of a step
        (bank.box_limits: the banks stay the one place for their limit logic): lo <= x <= hi
        per state, ±inf where a state is free. A K_C I_FD-dependent limit is taken at the
        step's start."""
        if not self.groups and not self.governors:
            self._limits = None
            return
        lo = np.full(self.nx, -np.inf)
        hi = np.full(self.nx, np.inf)
        if self.groups:
            ifd = self.field_current_at(x, y)
            vt = np.hypot(*self.terminal(y))
        for grp in self.groups:
            sl = slice(grp.offset, grp.offset + grp.bank.n_states)
            lo[sl], hi[sl] = grp.bank.box_limits(ifd[grp.units], vt[grp.units])
        for gov in self.governors:
            sl = slice(gov.offset, gov.offset + gov.bank.n_states)
            lo[sl], hi[sl] = gov.bank.box_limits()
        lo[self._frozen], hi[self._frozen] = -np.inf, np.inf  # frozen, not limited
        self._limits = (lo, hi)

    def project(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """x put inside the limits probed by begin_step, and per state the limit it sits at
        (-1 lower, +1 upper, 0 free); spm_sim.dae decides whether to hold it there."""
        lim = getattr(self, "_limits", None)
        if lim is None:
            if not self.groups and not self.governors:
                return x, None
            self.begin_step(x, y)
            lim = self._limits
        lo, hi = lim
        vt_groups = [g for g in self.groups if getattr(g.bank, "vt_limits", False)]
        if vt_groups:  # V_T-scaled limits at this iterate's V_T (ANDES IEEEX1's VarService)
            lo, hi = lo.copy(), hi.copy()
            vt = np.hypot(*self.terminal(y))
            for grp in vt_groups:
                sl = slice(grp.offset, grp.offset + grp.bank.n_states)
                lo[sl], hi[sl] = grp.bank.box_limits(None, vt[grp.units])
                frozen = self._frozen[sl]
                lo[sl][frozen], hi[sl][frozen] = -np.inf, np.inf
        x = np.minimum(np.maximum(x, lo), hi)
        return x, (x >= hi).astype(np.int8) - (x <= lo).astype(np.int8)

    def outputs(self, x: np.ndarray, y: np.ndarray) -> dict[str, np.ndarray]:
        """Per-machine outputs: P_e, Q_e, V_t, θ_t, E_fd, I_fd."""
        st = self.stator(x, y)
        vr, vi = self.terminal(y)
        return {"pe": st.pe, "qe": st.qe, "vt": np.hypot(vr, vi), "theta": np.arctan2(vi, vr),
                "efd": self.efd(x, y, st), "ifd": self.field_current(st, x)}


def _triplets(mat: sp.spmatrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, values) of a sparse matrix, stored entries included (fixed pattern)."""
    if not sp.isspmatrix_csr(mat):
        mat = sp.csr_matrix(mat)
    rows = np.repeat(np.arange(mat.shape[0]), np.diff(mat.indptr))
    return rows, mat.indices, mat.data
