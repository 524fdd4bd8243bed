"""Bus admittance matrix of the lossy Π-model network, and the changes events make to it.

Branch model as MATPOWER's makeYbus (MATPOWER User's Manual, Sec. 3.2): series
y_s = 1/(r + jx), total line charging b, off-nominal tap ratio τ e^{jθ_shift} on the from side
(TAP = 0 means 1), bus shunts (GS + jBS)/base_mva at V = 1 pu. Everything is converted to the
system base (spm_sim.units.S_BASE_MVA) here, once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from spm_sim.case import Case
from spm_sim.units import S_BASE_MVA


@dataclass
class BranchAdmittances:
    """Per-branch two-port admittances (system base), status not applied."""

    f: np.ndarray  # from-bus row
    t: np.ndarray  # to-bus row
    yff: np.ndarray
    yft: np.ndarray
    ytf: np.ndarray
    ytt: np.ndarray


def branch_admittances(case: Case) -> BranchAdmittances:
    br = case.branch
    zscale = S_BASE_MVA / case.base_mva  # z on the case base -> system base
    ys = 1.0 / ((br["BR_R"] + 1j * br["BR_X"]) * zscale)
    bc = br["BR_B"] / zscale
    tap = np.where(br["TAP"] == 0.0, 1.0, br["TAP"]) * np.exp(1j * np.deg2rad(br["SHIFT"]))
    ytt = ys + 0.5j * bc
    yff = ytt / (tap * np.conj(tap))
    yft = -ys / np.conj(tap)
    ytf = -ys / tap
    return BranchAdmittances(case.bus_rows(br["F_BUS"]), case.bus_rows(br["T_BUS"]),
                             yff, yft, ytf, ytt)


def bus_shunts(case: Case) -> np.ndarray:
    """Bus shunt admittances GS + jBS (MW, MVAr at 1 pu) on the system base."""
    return (case.bus["GS"] + 1j * case.bus["BS"]) / S_BASE_MVA


def make_ybus(case: Case, branch_status: np.ndarray | None = None,
              extra_shunt: np.ndarray | None = None) -> sp.csr_matrix:
    """Complex Ybus (system base). branch_status overrides BR_STATUS; extra_shunt (per bus,
    complex) adds e.g. fault or constant-impedance load admittances."""
    ba = branch_admittances(case)
    st = case.branch["BR_STATUS"] if branch_status is None else branch_status
    on = np.asarray(st, dtype=float) != 0.0
    n = case.n_bus
    rows = np.concatenate([ba.f[on], ba.f[on], ba.t[on], ba.t[on], np.arange(n)])
    cols = np.concatenate([ba.f[on], ba.t[on], ba.f[on], ba.t[on], np.arange(n)])
    shunt = bus_shunts(case)
    if extra_shunt is not None:
        shunt = shunt + extra_shunt
    vals = np.concatenate([ba.yff[on], ba.yft[on], ba.ytf[on], ba.ytt[on], shunt])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


def real_current_matrix(ybus: sp.spmatrix) -> sp.csr_matrix:
    """Real 2n x 2n form of I = Y V with V = [Vr; Vi], I = [Ir; Ii]: [[G, -B], [B, G]]."""
    g = sp.csr_matrix(ybus.real)
    b = sp.csr_matrix(ybus.imag)
    return sp.csr_matrix(sp.bmat([[g, -b], [b, g]]))


@dataclass
class NetworkState:
    """The network as events leave it: branch status, fault shunts and load admittances."""

    case: Case
    branch_status: np.ndarray = field(default=None)  # type: ignore[assignment]
    fault_shunt: np.ndarray = field(default=None)  # type: ignore[assignment]  # per bus row
    load_shunt: np.ndarray = field(default=None)  # type: ignore[assignment]  # per bus row

    def __post_init__(self) -> None:
        n = self.case.n_bus
        if self.branch_status is None:
            self.branch_status = (self.case.branch["BR_STATUS"] != 0).astype(float)
        if self.fault_shunt is None:
            self.fault_shunt = np.zeros(n, dtype=complex)
        if self.load_shunt is None:
            self.load_shunt = np.zeros(n, dtype=complex)

    def ybus(self) -> sp.csr_matrix:
        return make_ybus(self.case, self.branch_status, self.fault_shunt + self.load_shunt)

    def set_branch(self, row: int, in_service: bool) -> None:
        self.branch_status[row] = 1.0 if in_service else 0.0

    def add_fault(self, bus_row: int, r: float, x: float) -> None:
        self.fault_shunt[bus_row] = 1.0 / complex(r, x)

    def clear_fault(self, bus_row: int) -> None:
        self.fault_shunt[bus_row] = 0.0

    def faulted_buses(self) -> np.ndarray:
        return np.flatnonzero(self.fault_shunt != 0.0)
