"""AC power flow: full Newton-Raphson in polar coordinates, sparse, as MATPOWER's runpf
with its defaults (generator Q limits not enforced; MATPOWER newtonpf, tolerance 1e-8 on the
mismatch in pu, here tighter by default).

Reference: R. D. Zimmerman, C. E. Murillo-Sanchez, R. J. Thomas, "MATPOWER: Steady-State
Operations, Planning and Analysis Tools for Power Systems Research and Education", IEEE Trans.
Power Systems 26(1), 2011 (newtonpf, dSbus_dV, pfsoln).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from spm_sim.case import PQ, PV, REF, Case
from spm_sim.network import make_ybus
from spm_sim.units import S_BASE_MVA

log = logging.getLogger(__name__)


class PowerFlowError(RuntimeError):
    """The power flow did not converge."""


@dataclass
class PowerFlowResult:
    """Converged operating point; powers in pu on the system base, angles in rad."""

    vm: np.ndarray  # per bus
    va: np.ndarray  # per bus, rad
    pg: np.ndarray  # per generator (0 for out-of-service units)
    qg: np.ndarray
    pd: np.ndarray  # per bus load
    qd: np.ndarray
    iterations: int
    mismatch: float

    @property
    def v(self) -> np.ndarray:
        return self.vm * np.exp(1j * self.va)

    @property
    def losses_pu(self) -> float:
        return float(self.pg.sum() - self.pd.sum() - self.shunt_p_pu)

    shunt_p_pu: float = 0.0


def bus_types(case: Case) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ref, pv, pq bus rows (MATPOWER bustypes: a PV bus without an online unit is PQ)."""
    btype = case.bus["BUS_TYPE"].astype(int).copy()
    on = case.gen["GEN_STATUS"] > 0
    has_gen = np.zeros(case.n_bus, dtype=bool)
    has_gen[case.bus_rows(case.gen["GEN_BUS"][on])] = True
    btype[(btype == PV) & ~has_gen] = PQ
    ref = np.flatnonzero(btype == REF)
    if len(ref) == 0:
        raise PowerFlowError(f"case {case.name}: no reference bus (BUS_TYPE 3)")
    return ref, np.flatnonzero(btype == PV), np.flatnonzero(btype == PQ)


def _dsbus_dv(ybus: sp.csr_matrix, v: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """dS/dVa, dS/dVm (MATPOWER dSbus_dV, polar)."""
    ibus = ybus @ v
    diag_v = sp.diags(v)
    diag_i = sp.diags(ibus)
    diag_vn = sp.diags(v / np.abs(v))
    ds_dvm = diag_v @ np.conj(ybus @ diag_vn) + np.conj(diag_i) @ diag_vn
    ds_dva = 1j * diag_v @ np.conj(diag_i - ybus @ diag_v)
    return sp.csr_matrix(ds_dva), sp.csr_matrix(ds_dvm)


ROUNDOFF_ULPS = 64  # the floor of the mismatch in units of round-off of its terms


def run_power_flow(case: Case, tol: float = 1e-11, max_iter: int = 20,
                   flat_start: bool = False) -> PowerFlowResult:
    """Newton-Raphson AC power flow of a case (Q limits not enforced)."""
    ybus = make_ybus(case)
    ref, pv, pq = bus_types(case)
    gen = case.gen
    on = gen["GEN_STATUS"] > 0
    grow = case.bus_rows(gen["GEN_BUS"])
    pd = case.bus["PD"] / S_BASE_MVA
    qd = case.bus["QD"] / S_BASE_MVA
    sg = np.zeros(case.n_bus, dtype=complex)
    np.add.at(sg, grow[on], (gen["PG"][on] + 1j * gen["QG"][on]) / S_BASE_MVA)
    sbus = sg - (pd + 1j * qd)

    vm = np.ones(case.n_bus) if flat_start else case.bus["VM"].copy()
    va = np.zeros(case.n_bus) if flat_start else np.deg2rad(case.bus["VA"])
    if flat_start:
        va[:] = np.deg2rad(case.bus["VA"][ref[0]])
    vm[grow[on]] = gen["VG"][on]  # generator set points (MATPOWER runpf)
    v = vm * np.exp(1j * va)

    pvpq = np.concatenate([pv, pq])
    npv, npq = len(pv), len(pq)

    def mismatch(v: np.ndarray) -> np.ndarray:
        mis = v * np.conj(ybus @ v) - sbus
        return np.concatenate([mis[pvpq].real, mis[pq].imag])

    f = mismatch(v)
    # the mismatch cannot fall below the round-off of the sums it is made of, |V_i| sum_k
    # |Y_ik| |V_k| (tens of thousands of pu on a 2000-bus case): tol is raised to that floor
    floor = ROUNDOFF_ULPS * np.finfo(float).eps * float(np.max(
        np.abs(v) * (abs(ybus) @ np.abs(v))))
    if floor > tol:
        log.info("power flow %s: tolerance %.1e raised to the round-off floor %.1e pu",
                 case.name, tol, floor)
        tol = floor
    it = 0
    while np.max(np.abs(f)) > tol:
        if it >= max_iter:
            raise PowerFlowError(f"case {case.name}: Newton power flow did not converge in "
                                 f"{max_iter} iterations (mismatch {np.max(np.abs(f)):.3e} pu)")
        ds_dva, ds_dvm = _dsbus_dv(ybus, v)
        j11 = ds_dva[pvpq][:, pvpq].real
        j12 = ds_dvm[pvpq][:, pq].real
        j21 = ds_dva[pq][:, pvpq].imag
        j22 = ds_dvm[pq][:, pq].imag
        jac = sp.csc_matrix(sp.bmat([[j11, j12], [j21, j22]]))
        dx = -spla.spsolve(jac, f)
        va[pvpq] += dx[: npv + npq]
        vm[pq] += dx[npv + npq:]
        v = vm * np.exp(1j * va)
        f = mismatch(v)
        it += 1
    log.debug("power flow %s converged in %d iterations", case.name, it)

    s_calc = v * np.conj(ybus @ v)  # injection at every bus
    pg = np.where(on, gen["PG"] / S_BASE_MVA, 0.0)
    qg = np.zeros(case.n_gen)
    _assign_generator_q(case, grow, on, s_calc.imag + qd, ref, pv, qg)
    _assign_slack_p(grow, on, s_calc.real + pd, ref, pg)
    shunt_p = float(np.sum(case.bus["GS"] / S_BASE_MVA * vm**2))
    return PowerFlowResult(vm=vm, va=va, pg=pg, qg=qg, pd=pd, qd=qd, iterations=it,
                           mismatch=float(np.max(np.abs(f))), shunt_p_pu=shunt_p)


def _assign_generator_q(case: Case, grow: np.ndarray, on: np.ndarray, q_bus: np.ndarray,
                        ref: np.ndarray, pv: np.ndarray, qg: np.ndarray) -> None:
    """Reactive output of the units at PV/ref buses. Several units on one bus share it in
    proportion to their reactive ranges QMAX - QMIN (equally if all ranges are zero), the
    rule of MATPOWER's pfsoln."""
    qrange = np.abs(case.gen["QMAX"] - case.gen["QMIN"]) / S_BASE_MVA
    for b in np.concatenate([ref, pv]):
        units = np.flatnonzero(on & (grow == b))
        if len(units) == 0:
            continue
        w = qrange[units]
        w = w / w.sum() if w.sum() > 0 else np.full(len(units), 1.0 / len(units))
        qg[units] = q_bus[b] * w


def _assign_slack_p(grow: np.ndarray, on: np.ndarray, p_bus: np.ndarray, ref: np.ndarray,
                    pg: np.ndarray) -> None:
    """The first online unit at the reference bus takes the slack (MATPOWER pfsoln)."""
    for b in ref:
        units = np.flatnonzero(on & (grow == b))
        if len(units) == 0:
            continue
        others = pg[units[1:]].sum()
        pg[units[0]] = p_bus[b] - others
