"""Small-signal analysis of the structure-preserving DAE: linearization and modal analysis.

Linearization at a point (x0, y0) of dx/dt = f(x, y, u), 0 = g(x, y) (spm_sim.spm_model), with
the model's own analytic sparse Jacobian (SPMModel.jacobian) and the network eliminated:
    Δy = Y_x Δx,  Y_x = -g_y^-1 g_x          (g_y factorized once, sparse LU)
    dΔx/dt = A Δx + B Δu,  A = f_x + f_y Y_x = f_x - f_y g_y^-1 g_x,  B = f_u
(P. Kundur, "Power System Stability and Control", McGraw-Hill 1994, Sec. 12.1-12.2;
P. W. Sauer, M. A. Pai, "Power System Dynamics and Stability", Prentice Hall 1998, Sec. 8.2).
g does not depend on u, so B needs no network term. The machines' local measurements
(spm_sim.measurement.LocalMeasurement.QUANTITIES, machine-major rows) linearize to
Δmeas = C Δx + D Δu (D: E_fd = E_fd0 + u feeds u straight through to the E_fd measurement).

States kept: δ, ω of every machine; E'_d, E'_q for the two-axis model (the classical model
holds E' constant: those rows of f are zero and are dropped); GENROU's six (δ, ω, E'_d, E'_q,
ψ_kd, ψ_kq; spm_sim.genrou), a GENCLS unit's δ, ω only (its E' and damper fluxes stand still,
dropped as the classical model's), a GENSAL unit's five (its E'_d stays 0); the states of
every bank group of the plant (exciters when they are in the loop, governors, and any other
bank family: ``bank_groups``), named and assigned to machines through the bank's own state
bookkeeping (``bank_states``: its n_states, state names, units), so a new bank that follows
that protocol needs no change here. Non-windup limits of the exciters and governors
(TGOV1's valve): the linearization is about a point where no limited state sits at its limit
(checked through each bank's own ``box_limits``, ``limit_margin``); at a limit the model is
not differentiable and the result would not describe small motions.

Modal analysis (Kundur Sec. 12.2): eigenvalues λ_i, right eigenvectors v_i (columns), left
eigenvectors w_i (w_i^T v_i = 1); frequency f = Im λ / 2π, damping ratio ζ = -Re λ / |λ|;
participation factor of state k in mode i p_ki = |v_ki| |w_ik| / Σ_k |v_ki| |w_ik| (the
magnitude form of I. J. Pérez-Arriaga, G. C. Verghese, F. C. Schweppe, "Selective modal
analysis with applications to electric power systems", IEEE Trans. PAS 101(9), 1982, as in
ANDES's EIG routine), summed per machine over the machine's own states (and its exciter's and
controller's). A mode is electromechanical when it oscillates and the rotor angles and speeds
hold at least half its participation (Kundur Sec. 12.3's classification by participation).
Mode shape of an electromechanical mode: the speed components of v_i, scaled so that the
largest is 1 (Kundur Sec. 12.2.3).

Solvers: dense ``scipy.linalg.eig`` (every eigenvalue, left and right vectors at once) up to
``DENSE_MAX_STATES``; above it (or on request) ARPACK shift-invert
(``scipy.sparse.linalg.eigs`` with ``sigma``) on the sparse DAE Jacobian without forming A:
(A - σI)^-1 v is the x-part of the solution of [[f_x - σI, f_y], [g_x, g_y]] [x; y] = [v; 0]
(one sparse LU per shift; the transposed system gives the left eigenvectors), a few shifts
spread over the electromechanical band. ``scripts/bench_small_signal.py`` measures where
dense eig stops being cheap.

Longer than 500 lines because the linearization, the sparse shift-invert path and the modal
analysis share one state bookkeeping (StateInfo) and one mode ordering; apart they would
pass both around.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from spm_sim.banks import bank_groups, bank_states, box_limits
from spm_sim.interface import MachineId
from spm_sim.measurement import LocalMeasurement
from spm_sim.units import OMEGA_S

log = logging.getLogger(__name__)

MEASUREMENT_QUANTITIES = LocalMeasurement.QUANTITIES  # rows of C per machine, in this order
N_MEAS = len(MEASUREMENT_QUANTITIES)
# |λ| (1/s) below which an eigenvalue counts as zero. With D = 0 the angle reference and the
# common speed form a defective double zero, which a dense solver splits into a pair
# ±√(ε‖A‖) ~ 1e-6 (measured: 1.0e-6 on the stressed data); 1e-5 1/s is a time constant of a
# day, no dynamics of interest.
ZERO_TOL = 1e-5
ELECTROMECHANICAL_SHARE = 0.5  # δ, ω share of participation that makes a mode electromechanical
DENSE_MAX_STATES = 3000  # above this, dense eig costs minutes (scripts/bench_small_signal.py)
# shift-invert: shifts every 0.25 Hz along the electromechanical band (rad/s), the modes
# nearest each (on the 118-bus case this finds the 40 least-damped of its 53
# electromechanical modes; test_small_signal.py checks the 10 least-damped)
SPARSE_SHIFTS = tuple(2.0 * math.pi * 0.25 * k for k in range(1, 15))
SPARSE_MODES_PER_SHIFT = 16
ARPACK_TOL = 1e-10  # relative accuracy of the Ritz values of (A - σI)^-1
ARPACK_MAXITER = 300  # restarts; a shift that needs more meets a cluster: keep what converged


# ----------------------------------------------------------------------------- linearization
@dataclass
class StateInfo:
    """What each state of a linear model is: names, machine (0-based, -1 = none), kind."""

    names: list[str]
    machine: np.ndarray
    # delta | omega | ed_p | eq_p | psi_kd | psi_kq | exciter | governor | controller, or
    # another bank family's name (bank_groups), other (a state of no known bank)
    kind: list[str]

    def __len__(self) -> int:
        return len(self.names)

    def extended(self, other: StateInfo) -> StateInfo:
        return StateInfo(self.names + other.names, np.concatenate([self.machine, other.machine]),
                         self.kind + other.kind)


@dataclass
class LimitCheck:
    """Non-windup limits of the bank states (exciters, governors) at the linearization point."""

    n_limited: int  # states with a finite limit
    n_at_limit: int
    min_margin: float  # smallest distance of a limited state to its limit (inf if none)
    worst_state: str


@dataclass
class PlantLinearization:
    """dΔx/dt = A Δx + B Δu, Δmeas = C Δx + D Δu about (x0, y0), reduced states ``keep``.
    A, C, D are None when only the sparse form was built (``linearize(dense=False)``)."""

    a: np.ndarray | None
    b: np.ndarray  # (n, m)
    c: np.ndarray | None  # (N_MEAS m, n)
    d: np.ndarray | None  # (N_MEAS m, m)
    keep: np.ndarray  # indices of the reduced states in SPMModel's x
    states: StateInfo
    x0: np.ndarray
    y0: np.ndarray
    n_machines: int
    machine_buses: np.ndarray
    max_f: float  # max |f| at the point: 0 at an equilibrium
    limits: LimitCheck
    jacobian: sp.csc_matrix  # the full d[f; g]/d[x; y] at the point (for shift-invert)
    nx_full: int
    seconds: float  # time to linearize

    @property
    def n(self) -> int:
        return len(self.keep)

    def shift_invert_system(self) -> ShiftInvertSystem:
        return ShiftInvertSystem(self.jacobian, self.nx_full, self.keep)


def _machine_blocks(model, classical: bool) -> list[tuple[str, int, np.ndarray]]:
    """(state kind, block k of x[k m: (k + 1) m], machines whose state is kept)."""
    m = model.m
    every = np.arange(m)
    if classical:
        return [("delta", 0, every), ("omega", 1, every)]
    blocks = [("delta", 0, every), ("omega", 1, every), ("ed_p", 2, every), ("eq_p", 3, every)]
    if not model.genrou:
        return blocks
    # a GENCLS unit of a GENROU bank (spm_sim.genrou): its E'_d, E'_q and damper fluxes
    # stand still (E' constant; the damper rows are zero): dropped, as the classical model's;
    # a GENSAL unit's E'_d too (no q-axis transient winding: its row is zero)
    moving = np.flatnonzero(model.mach.dampers > 0.0)
    with_ed = np.flatnonzero((model.mach.dampers > 0.0) & ~model.mach.salient)
    return ([("delta", 0, every), ("omega", 1, every), ("ed_p", 2, with_ed)]
            + [(label, k, moving) for label, k in (("eq_p", 3), ("psi_kd", 4), ("psi_kq", 5))])


def _state_info(model, classical: bool) -> tuple[np.ndarray, StateInfo]:
    m = model.m
    names: list[str] = []
    machine: list[int] = []
    kind: list[str] = []
    keep: list[int] = []

    def add(index: int, name: str, unit: int, label: str) -> None:
        keep.append(index)
        names.append(name)
        machine.append(unit)
        kind.append(label)

    for label, k, units in _machine_blocks(model, classical):
        for j in units:
            add(k * m + int(j), f"{label}[{int(MachineId.from_position(int(j)))}]", int(j),
                label)
    for family, grp in bank_groups(model):
        bank = grp.bank
        kind_name = getattr(bank, "KIND", type(bank).__name__)
        for s, (i, name) in enumerate(bank_states(bank)):
            unit = int(grp.units[i]) if i >= 0 else -1
            where = f"[{int(MachineId.from_position(unit))}]" if unit >= 0 else ""
            add(grp.offset + s, f"{kind_name}.{name}{where}", unit, family)
    named = set(keep)
    machine_rows = (4 + (model.mach.n_extra_per_machine if model.genrou else 0)) * m
    stray = [k for k in range(machine_rows, model.nx) if k not in named]
    if stray:  # states of no known bank: linearized all the same, without a name
        log.warning("%d states belong to no bank group; named x[k]", len(stray))
        for k in stray:
            add(k, f"x[{k}]", -1, "other")
    order = np.argsort(keep, kind="stable")
    keep_arr = np.asarray(keep)[order]
    return keep_arr, StateInfo([names[i] for i in order], np.asarray(machine)[order],
                               [kind[i] for i in order])


def _input_matrix(model, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """f_u (nx_full × m): where u enters (spm_sim.spm_model.SPMModel.efd)."""
    m, mach = model.m, model.mach
    fu = np.zeros((model.nx, m))
    if mach.classical or model.exciter_input == "none":
        return fu
    # E_fd = E_fd0 + u where no exciter bank drives the unit (SPMModel.efd): every unit
    # with direct_efd; with avr_summing and controller_es those without a bank (with
    # controller_es a unit whose controller acts beside its exciter keeps the bank)
    direct = ~model.has_bank
    j = np.flatnonzero(direct)
    fu[3 * m + j, j] = 1.0 / mach.td0[j]  # T'_d0 dE'_q/dt = ... + E_fd0 + u
    if model.groups:
        vr, vi = model.terminal(y)
        vt = np.hypot(vr, vi)
        ifd = model.field_current_at(x, y)
        st = model.stator(x, y)
        u_in = model.exciter_inputs(x, st)  # the controller's u and any stabilizer's V_SS
        for grp in model.groups:
            xs = x[grp.offset: grp.offset + grp.bank.n_states]
            extra = ((model.stator_inputs(st, x, y, grp.units)[1],)
                     if getattr(grp.bank, "stator_input", False) else ())
            dfdu = grp.bank.jacobian(xs, vt[grp.units], u_in[grp.units], ifd[grp.units],
                                     *extra)[2].toarray()
            fu[grp.offset: grp.offset + grp.bank.n_states][:, grp.units] = dfdu
    return fu


def _power_partials(model, x: np.ndarray, y: np.ndarray
                    ) -> dict[str, list[tuple[str, np.ndarray, np.ndarray]]]:
    """P_e and Q_e partials per machine: "pe"/"qe" -> [(space "x"|"y", column, value)]."""
    m, nb, mach = model.m, model.n_bus, model.mach
    j = np.arange(m)
    c_vr, c_vi = model.bus, nb + model.bus
    out: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = {}
    if model.genrou:  # GENROU's gradient rows D_DELTA ... D_VI (spm_sim.genrou)
        vr, vi = model.terminal(y)
        delta, _, ed, eq = model.split(x)
        g = mach.point(delta, ed, eq, x[4 * m:5 * m], x[5 * m:6 * m], vr, vi, grad=True).grad
        cols = [("x", j), ("x", 2 * m + j), ("x", 3 * m + j), ("x", 4 * m + j),
                ("x", 5 * m + j), ("y", c_vr), ("y", c_vi)]
        for key in ("pe", "qe"):
            out[key] = [(space, col, g[key][i]) for i, (space, col) in enumerate(cols)]
        return out
    p = mach.partials(model.stator(x, y))
    for key in ("pe", "qe"):
        terms = [("x", j, p[f"{key}_delta"])]
        if not mach.classical:
            terms += [("x", 2 * m + j, p[f"{key}_ed"]), ("x", 3 * m + j, p[f"{key}_eq"])]
        out[key] = [*terms, ("y", c_vr, p[f"{key}_vr"]), ("y", c_vi, p[f"{key}_vi"])]
    return out


def _measurement_matrices(model, x: np.ndarray, y: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H_x, H_y, D): ∂meas/∂x (full x), ∂meas/∂y, ∂meas/∂u of every machine's
    LocalMeasurement quantities (machine-major rows, MEASUREMENT_QUANTITIES order)."""
    m, nb, mach = model.m, model.n_bus, model.mach
    q = {name: i for i, name in enumerate(MEASUREMENT_QUANTITIES)}
    hx = np.zeros((N_MEAS * m, model.nx))
    hy = np.zeros((N_MEAS * m, model.ny))
    dm = np.zeros((N_MEAS * m, m))
    vr, vi = model.terminal(y)
    vt2 = vr * vr + vi * vi
    vt = np.sqrt(vt2)
    j = np.arange(m)
    c_vr, c_vi = model.bus, nb + model.bus
    row = N_MEAS * j
    hy[row + q["v_t"], c_vr] = vr / vt
    hy[row + q["v_t"], c_vi] = vi / vt
    hx[row + q["delta_rel"], j] = 1.0  # δ - atan2(V_i, V_r)
    hy[row + q["delta_rel"], c_vr] = vi / vt2
    hy[row + q["delta_rel"], c_vi] = -vr / vt2
    hx[row + q["omega"], m + j] = 1.0
    for key, terms in _power_partials(model, x, y).items():
        r = row + q[f"{key[0]}_e"]
        for space, col, val in terms:
            (hx if space == "x" else hy)[r, col] = val
    if not mach.classical:
        hx[row + q["e_q_prime"], 3 * m + j] = 1.0
    r_efd = row + q["e_fd"]
    if not mach.classical and model.exciter_input != "none":
        direct = ~model.has_bank  # as in _input_matrix
        dm[r_efd[direct], j[direct]] = 1.0  # E_fd = E_fd0 + u
        for grp in model.groups:
            rr, cc = grp.bank.defd_dx.nonzero()
            units = grp.units[rr]
            if grp.bank.speed_output:  # E_fd = (1 + ω/ω_s) E_FD(bank) (SPMModel.efd)
                xs = x[grp.offset: grp.offset + grp.bank.n_states]
                hx[r_efd[units], m + units] = grp.bank.efd(xs)[rr] / OMEGA_S
                hx[r_efd[units], grp.offset + cc] = 1.0 + x[m + units] / OMEGA_S
            else:
                hx[r_efd[units], grp.offset + cc] = 1.0
    # the network sits at the same (V_r, V_i) in every column: no other dependence
    return hx, hy, dm


def limit_margin(model, x: np.ndarray, y: np.ndarray, states: StateInfo | None = None,
                 keep: np.ndarray | None = None) -> LimitCheck:
    """Distance of every bank state with a non-windup limit (exciters, governors, any bank
    group with ``box_limits``) to that limit; V_T-scaled and K_C I_FD-dependent limits at
    the point's V_T and I_FD."""
    groups = bank_groups(model)
    if not groups:
        return LimitCheck(0, 0, math.inf, "")
    # the per-machine inputs a bank's box_limits may name
    inputs = {"vt": np.hypot(*model.terminal(y)), "omega": x[model.m:2 * model.m]}
    if model.groups:  # the field current: only the exciters' limits read it
        inputs["ifd"] = model.field_current_at(x, y)
    margins, labels = [], []
    where = {int(k): i for i, k in enumerate(keep)} if keep is not None else {}
    for _, grp in groups:
        lim = box_limits(grp, inputs)
        if lim is None:
            continue
        lo, hi = lim
        xs = x[grp.offset: grp.offset + grp.bank.n_states]
        for s in np.flatnonzero(np.isfinite(lo) | np.isfinite(hi)):
            for bound, dist in ((hi[s], hi[s] - xs[s]), (lo[s], xs[s] - lo[s])):
                if np.isfinite(bound):
                    margins.append(float(dist))
                    i = where.get(grp.offset + int(s))
                    labels.append(states.names[i] if states is not None and i is not None
                                  else f"x[{grp.offset + int(s)}]")
    if not margins:
        return LimitCheck(0, 0, math.inf, "")
    arr = np.asarray(margins)
    k = int(np.argmin(arr))
    return LimitCheck(len(arr), int(np.sum(arr <= 1e-9)), float(arr[k]), labels[k])


def _warn_dropped_inputs(fu: np.ndarray, keep: np.ndarray) -> None:
    """A dropped state that u drives would be a path the closed loop leaves out: said, not
    hidden. (A GENCLS unit's E'_q, the one such state once, no longer takes E_fd:
    spm_sim.genrou.)"""
    dropped = np.ones(fu.shape[0], dtype=bool)
    dropped[keep] = False
    units = np.flatnonzero(np.any(fu[dropped] != 0.0, axis=0))
    if len(units):
        log.warning("u of machine(s) %s reaches a dropped state; the linear model holds it "
                    "constant", [int(MachineId.from_position(int(j)))
                                                       for j in units])


def linearize(sim, x: np.ndarray | None = None, y: np.ndarray | None = None,
              require_inactive_limits: bool = True, dense: bool | None = None
              ) -> PlantLinearization:
    """The plant's linear model at the simulator's current point (or at x, y).

    ``sim``: a spm_sim.simulator.Simulator (its model, network and held u are used).
    At t = 0 the point is the power-flow equilibrium. Raises ValueError when an exciter or
    governor state sits at a limit and ``require_inactive_limits``. ``dense``: form A, C, D
    (None: when the model has at most DENSE_MAX_STATES states); without them only the sparse
    Jacobian (for shift-invert) and B are kept.
    """
    t0 = time.perf_counter()
    model = sim.model
    x = np.array(sim.x if x is None else x, dtype=float)
    y = np.array(sim.y if y is None else y, dtype=float)
    nx = model.nx
    keep, states = _state_info(model, model.mach.classical)
    if dense is None:
        dense = len(keep) <= DENSE_MAX_STATES
    limits = limit_margin(model, x, y, states, keep)
    if require_inactive_limits and limits.n_at_limit:
        raise ValueError(f"{limits.n_at_limit} exciter or governor state(s) at a non-windup "
                         f"limit (e.g. {limits.worst_state}): the model is not differentiable "
                         "there")
    f, _ = model.residual(x, y)
    jac = model.jacobian(x, y).tocsc()
    fu = _input_matrix(model, x, y)
    _warn_dropped_inputs(fu, keep)
    b = fu[keep]
    a = c = d = None
    if dense:
        fx, fy = jac[:nx, :nx], jac[:nx, nx:]
        gx, gy = jac[nx:, :nx], jac[nx:, nx:]
        lu = spla.splu(gy.tocsc())
        yx = -lu.solve(np.asarray(gx[:, keep].todense()))  # Δy = Y_x Δx
        a = fx[keep][:, keep].toarray() + np.asarray(fy[keep] @ yx)
        hx, hy, d = _measurement_matrices(model, x, y)
        c = hx[:, keep] + hy @ yx
    max_f = float(np.max(np.abs(f[keep]))) if len(keep) else 0.0
    seconds = time.perf_counter() - t0
    log.info("linearized %d states (%d full, %d algebraic%s) in %.3f s, max |f| = %.2e",
             len(keep), nx, model.ny, "" if dense else "; sparse only", seconds, max_f)
    return PlantLinearization(a=a, b=b, c=c, d=d, keep=keep, states=states, x0=x, y0=y,
                              n_machines=model.m, machine_buses=np.asarray(sim.machine_buses),
                              max_f=max_f, limits=limits, jacobian=jac, nx_full=nx,
                              seconds=seconds)


# ----------------------------------------------------------------------------- sparse path
class ShiftInvertSystem:
    """(A - σI)^-1 and its transpose from the sparse DAE Jacobian, A never formed."""

    def __init__(self, jac: sp.spmatrix, nx_full: int, keep: np.ndarray):
        jac = sp.csc_matrix(jac)
        n_full = jac.shape[0]
        # states not kept (classical E'_d, E'_q: zero rows) become algebraic "x = 0" rows
        drop = np.setdiff1d(np.arange(nx_full), keep)
        self.nx_full = nx_full
        self.keep = np.asarray(keep)
        self.n = len(keep)
        self.n_full = n_full
        self._jac = jac
        self._drop = drop

    def matrix(self, sigma: complex) -> sp.csc_matrix:
        """[[f_x - σI, f_y], [g_x, g_y]] with dropped states pinned (identity rows/cols)."""
        n_full = self.n_full
        shift = np.zeros(n_full, dtype=complex)
        shift[self.keep] = sigma
        mat = self._jac.astype(complex) - sp.diags(shift)
        if len(self._drop):
            keep_rows = np.ones(n_full, dtype=bool)
            keep_rows[self._drop] = False
            mask = sp.diags(keep_rows.astype(float))
            pin = sp.diags((~keep_rows).astype(float))
            mat = mask @ mat @ mask + pin
        return sp.csc_matrix(mat)

    def operators(self, sigma: complex) -> tuple[spla.LinearOperator, spla.LinearOperator]:
        """(A - σI)^-1 and (A - σI)^-T as LinearOperators (one sparse LU)."""
        lu = spla.splu(self.matrix(sigma))
        n, keep = self.n, self.keep
        rhs = np.zeros(self.n_full, dtype=complex)

        def solve(v: np.ndarray, trans: str) -> np.ndarray:
            rhs[:] = 0.0
            rhs[keep] = np.ravel(v)
            return lu.solve(rhs, trans=trans)[keep]

        fwd = spla.LinearOperator((n, n), matvec=lambda v: solve(v, "N"), dtype=complex)
        tr = spla.LinearOperator((n, n), matvec=lambda v: solve(v, "T"), dtype=complex)
        return fwd, tr

    def eigs(self, shifts: tuple[float, ...] = SPARSE_SHIFTS, k: int = SPARSE_MODES_PER_SHIFT,
             real_shift: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eigenvalues near σ = real_shift + jω for each ω in ``shifts`` (rad/s), with right
        and left eigenvectors (w^T v = 1), duplicates across shifts merged."""
        lam_all, v_all, w_all = [], [], []
        k = min(k, self.n - 2)
        for omega in shifts:
            sigma = complex(real_shift, omega)
            fwd, tr = self.operators(sigma)
            # ARPACK on (A - σI)^-1 directly: its eigenvalues are 1/(λ - σ)
            mu, v = _arpack(fwd, k, sigma)
            mu_t, w = _arpack(tr, k, sigma)
            lam = sigma + 1.0 / mu
            lam_t = sigma + 1.0 / mu_t
            for i, li in enumerate(lam):
                jt = int(np.argmin(np.abs(lam_t - li)))
                if abs(lam_t[jt] - li) > 1e-6 * max(1.0, abs(li)):
                    continue  # the transposed run missed it: no left vector, skip
                if lam_all and np.min(np.abs(np.asarray(lam_all) - li)) < 1e-8 * max(1, abs(li)):
                    continue
                vi, wi = v[:, i], w[:, jt]
                wi = wi / (wi @ vi)
                lam_all.append(li)
                v_all.append(vi)
                w_all.append(wi)
        return np.asarray(lam_all), np.column_stack(v_all), np.column_stack(w_all)


def _arpack(op: spla.LinearOperator, k: int, sigma: complex) -> tuple[np.ndarray, np.ndarray]:
    """The k largest-magnitude eigenpairs of op; on non-convergence (clusters of nearly equal
    eigenvalues near σ) the converged ones, with a warning."""
    try:
        return spla.eigs(op, k=k, which="LM", tol=ARPACK_TOL, maxiter=ARPACK_MAXITER)
    except spla.ArpackNoConvergence as exc:
        log.warning("shift %.3f%+.3fj: ARPACK converged %d of %d eigenpairs", sigma.real,
                    sigma.imag, len(exc.eigenvalues), k)
        return exc.eigenvalues, exc.eigenvectors


# ----------------------------------------------------------------------------- modal analysis
@dataclass
class Mode:
    """One mode (a conjugate pair counted once, Im λ >= 0)."""

    index: int  # into ModalResult.eigenvalues
    eigenvalue: complex  # s-plane (for a discrete model: ln(z)/dt)
    z: complex | None  # discrete-time eigenvalue, None for a continuous model
    freq_hz: float
    damping_ratio: float  # -Re λ / |λ|; NaN for a zero eigenvalue
    kind: str  # oscillatory | real | zero
    electromechanical: bool
    rotor_share: float  # δ, ω share of the participation
    machine_participation: np.ndarray  # per machine, sums to <= 1 (rest: no machine)
    top_participants: list[dict]
    top_states: list[dict]
    shape: np.ndarray | None  # electromechanical: speed components of v, max |.| = 1


@dataclass
class ModalResult:
    eigenvalues: np.ndarray  # s-plane, every eigenvalue
    z: np.ndarray | None  # discrete-time eigenvalues (None: continuous model)
    dt: float | None
    modes: list[Mode]  # least-damped first; zero modes last
    participation: np.ndarray  # (states, eigenvalues), columns sum to 1
    states: StateInfo
    method: str
    seconds: float
    n_machines: int
    extra: dict = field(default_factory=dict)

    def oscillatory(self, electromechanical_only: bool = False) -> list[Mode]:
        return [md for md in self.modes if md.kind == "oscillatory"
                and (md.electromechanical or not electromechanical_only)]


def _participation(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """|v_ki| |w_ik| normalized per mode (columns)."""
    p = np.abs(v) * np.abs(w)
    s = p.sum(axis=0)
    return p / np.where(s > 0.0, s, 1.0)


def s_plane(z: np.ndarray, dt: float) -> np.ndarray:
    """s-plane equivalents ln(z)/dt of discrete-time eigenvalues (principal branch: |Im s| <=
    π/dt, the Nyquist limit; z = 0 maps to -inf)."""
    with np.errstate(divide="ignore"):
        return np.log(z.astype(complex)) / dt


def classify(lam: complex, zero_tol: float = ZERO_TOL) -> tuple[str, float, float]:
    """(kind, freq_hz, damping_ratio) of one s-plane eigenvalue."""
    mag = abs(lam)
    if not np.isfinite(mag):
        return "real", 0.0, 1.0
    if mag <= zero_tol:
        return "zero", 0.0, math.nan
    if abs(lam.imag) <= zero_tol:
        return "real", 0.0, -lam.real / mag
    return "oscillatory", abs(lam.imag) / (2.0 * math.pi), -lam.real / mag


def modal_analysis(a: np.ndarray | None, states: StateInfo, n_machines: int,
                   machine_buses: np.ndarray | None = None, dt: float | None = None,
                   method: str = "auto", shift_invert: ShiftInvertSystem | None = None,
                   n_top: int = 5) -> ModalResult:
    """Eigenvalues, participation factors, modes of dΔx/dt = A Δx (dt None) or of
    Δx_{k+1} = A Δx_k (dt = the sample period: z-plane, modes from ln(z)/dt).

    method: "dense" (scipy.linalg.eig), "sparse" (shift-invert on ``shift_invert``: only the
    modes near the electromechanical band), "auto" (dense up to DENSE_MAX_STATES states).
    """
    t0 = time.perf_counter()
    n = len(states)
    if method == "auto":
        method = "dense" if n <= DENSE_MAX_STATES or shift_invert is None else "sparse"
    if method == "dense":
        if a is None:
            raise ValueError("dense modal analysis needs the state matrix")
        lam, w, v = sla.eig(a, left=True, right=True)
        # scipy: a^H w = conj(λ) w ... here w columns satisfy w^H a = λ w^H; use w* as the
        # left vector in the w^T v = 1 normalization
        wl = np.conj(w)
        wl = wl / np.sum(wl * v, axis=0)
    elif method == "sparse":
        if shift_invert is None or dt is not None:
            raise ValueError("sparse modal analysis needs a continuous plant's ShiftInvertSystem")
        lam, v, wl = shift_invert.eigs()
    else:
        raise ValueError(f"method must be auto, dense or sparse, not {method!r}")
    z = None
    if dt is not None:
        z = lam
        lam = s_plane(z, dt)
    part = _participation(v, wl)
    buses = machine_buses if machine_buses is not None else np.arange(1, n_machines + 1)
    modes = _modes(lam, z, v, part, states, n_machines, buses, n_top)
    seconds = time.perf_counter() - t0
    log.info("modal analysis (%s) of %d states: %d eigenvalues in %.3f s", method, n, len(lam),
             seconds)
    return ModalResult(eigenvalues=lam, z=z, dt=dt, modes=modes, participation=part,
                       states=states, method=method, seconds=seconds, n_machines=n_machines)


def _modes(lam: np.ndarray, z: np.ndarray | None, v: np.ndarray, part: np.ndarray,
           states: StateInfo, n_machines: int, buses: np.ndarray, n_top: int) -> list[Mode]:
    rotor = np.array([k in ("delta", "omega") for k in states.kind])
    speed = np.array([k == "omega" for k in states.kind])
    speed_machine = states.machine[speed]
    has_machine = states.machine >= 0
    modes: list[Mode] = []
    for i, li in enumerate(lam):
        kind, freq, zeta = classify(li)
        if kind == "oscillatory" and li.imag < 0:
            continue  # conjugate pair counted once
        p = part[:, i]
        mp = np.bincount(states.machine[has_machine], weights=p[has_machine],
                         minlength=n_machines)
        rshare = float(p[rotor].sum())
        electromech = kind == "oscillatory" and rshare >= ELECTROMECHANICAL_SHARE
        order = np.argsort(-mp)[:n_top]
        top = [{"machine": int(MachineId.from_position(int(j))), "bus": int(buses[j]),
                "participation": float(mp[j])} for j in order if mp[j] > 0.0]
        s_order = np.argsort(-p)[:n_top]
        top_states = [{"state": states.names[k], "participation": float(p[k])} for k in s_order]
        shape = None
        if electromech and speed.any():
            comp = v[speed, i]
            big = comp[np.argmax(np.abs(comp))]
            shape = np.zeros(n_machines, dtype=complex)
            shape[speed_machine] = comp / big if big != 0 else comp
        modes.append(Mode(index=i, eigenvalue=complex(li), z=None if z is None else complex(z[i]),
                          freq_hz=freq, damping_ratio=zeta, kind=kind,
                          electromechanical=electromech, rotor_share=rshare,
                          machine_participation=mp, top_participants=top, top_states=top_states,
                          shape=shape))
    modes.sort(key=_mode_order)
    return modes


def _mode_order(md: Mode) -> tuple:
    """Least-damped first (unstable ones lead), zero eigenvalues last; slow before fast."""
    if md.kind == "zero":
        return (2, 0.0, 0.0)
    return (0 if md.kind == "oscillatory" or md.damping_ratio < 0 else 1, md.damping_ratio,
            abs(md.eigenvalue.real))


# ----------------------------------------------------------------------------- discretization
def discretize(a: np.ndarray, b: np.ndarray, dt: float, method: str = "zoh",
               substeps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(Φ, Γ) of Δx_{k+1} = Φ Δx_k + Γ Δu_k with u held over [t_k, t_k + dt).

    "zoh": exact, the physical sampled-data plant (expm of [[A, B], [0, 0]] dt).
    "trapezoid": the simulator's own step (spm_sim.dae, ``substeps`` trapezoid steps of
    dt/substeps with u held), for checks against the simulator.
    """
    n, m = b.shape
    if method == "zoh":
        big = np.zeros((n + m, n + m))
        big[:n, :n] = a
        big[:n, n:] = b
        e = sla.expm(big * dt)
        return e[:n, :n], e[:n, n:]
    if method == "trapezoid":
        h = dt / substeps
        eye = np.eye(n)
        lu = sla.lu_factor(eye - 0.5 * h * a)
        phi_h = sla.lu_solve(lu, eye + 0.5 * h * a)
        gam_h = sla.lu_solve(lu, h * b)
        phi, gam = eye.copy(), np.zeros_like(b)
        for _ in range(substeps):
            phi, gam = phi_h @ phi, phi_h @ gam + gam_h
        return phi, gam
    raise ValueError(f"discretization method must be zoh or trapezoid, not {method!r}")
