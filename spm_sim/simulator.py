"""Stepping API of the grid simulator (docs/design.md, "Simulator core API").

    sim = Simulator(scenario)   # power flow + initialization: every derivative zero
    sim.measurements(); sim.advance(u); sim.snapshot(); sim.machine_params(j); sim.done

Event timing: an event at t_e is applied when the integration reaches t_e (a solver step
that straddles t_e is split there); the algebraic variables are then re-solved with the
states frozen. Samples at t_k = t_e show the state just after the event (right limit).

E_fd (scenario key exciter_input, spm_sim.spm_model.EXCITER_INPUTS): "avr_summing" - from the
unit's IEEE exciter bank (spm_sim.exciters), u added at its summing junction (error =
V_REF + u - V_C); a unit whose dynamics entry says `exciter: none` gets E_fd0 + u.
"direct_efd" - E_fd = E_fd0 + u. "controller_es" - the paper's Table I: E_fd = E_fd0 + u for
a unit whose controller replaces its exciter (aec, rnc, a plug-in kind with
replaces_exciter: the controller is its excitation system), its IEEE exciter with u at its
summing junction for a unit whose controller acts beside it (kind none, u = 0; a plug-in kind
such as a PSS): Scenario.keeps_exciter. "none" - E_fd = E_fd0, u ignored.
The classical model ignores E_fd (constant E').
u is held over each control period (zero-order hold).

Divergence (SimulationDiverged(t, machines, reason); machines 0-based):
- loss of synchronism: some machine's rotor angle deviates from the centre of inertia
  δ_COI = Σ H_j δ_j / Σ H_j by more than `max_angle_deviation` (default π rad; scenario key
  solver.max_angle_deviation), checked after every solver step; machines = those beyond it,
  largest deviation first. Units tripped by a gen_trip event are left out of both the sums
  and the test (their frozen angle is not held to the network's any more);
- Newton failure (trapezoid or algebraic re-solve) or a non-finite state: machines = the five
  largest COI deviations.
The simulator then keeps its last good state (no NaN reaches the outputs) and refuses to
advance further.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from spm_sim.case import Case, CaseSpec, load_case
from spm_sim.dae import NewtonError, TrapezoidalSolver
from spm_sim.dynamics import (
    MachineData,
    MachineParams,
    case_machine_data,
    load_dynamics,
    nominal_params,
)
from spm_sim.events import Event, apply_event, event_record
from spm_sim.exciters import field_voltage_limits, make_exciter_bank
from spm_sim.genrou import GenrouBank
from spm_sim.governors import Ieeeg1Bank, Tgov1Bank
from spm_sim.interface import machine_names
from spm_sim.loads import LoadModel
from spm_sim.machines import MachineBank, MachineInit
from spm_sim.measurement import MeasurementSet
from spm_sim.network import NetworkState
from spm_sim.paths import software_version
from spm_sim.powerflow import PowerFlowResult, run_power_flow
from spm_sim.scenario import Scenario, load_scenario
from spm_sim.sparse_lu import DEFAULT_BACKEND as DEFAULT_LU
from spm_sim.spm_model import (
    WITH_EXCITERS,
    ExciterGroup,
    GovernorGroup,
    SPMModel,
    StabilizerGroup,
)
from spm_sim.stabilizers import BANKS as STABILIZER_BANKS
from spm_sim.trajectory import RunMetadata, Trajectory, TrajectoryRecorder

log = logging.getLogger(__name__)

DEFAULT_MAX_ANGLE_DEVIATION = math.pi


class SimulationDiverged(RuntimeError):  # noqa: N818 (name fixed by docs/design.md)
    """The simulation cannot go on: Newton failed or synchronism was lost.

    t: time (s) of the failure; machines: 0-based indices of the machines concerned;
    reason: text."""

    def __init__(self, t: float, machines: list[int], reason: str):
        self.t = float(t)
        self.machines = [int(j) for j in machines]
        self.reason = reason
        names = ", ".join(machine_names(self.machines[:10]))
        more = "" if len(self.machines) <= 10 else f" (+{len(self.machines) - 10} more)"
        super().__init__(f"simulation diverged at t={self.t:.4f} s: {reason} [{names}{more}]")


@dataclass(frozen=True)
class Snapshot:
    """The whole system at one sample (system base, rad, rad/s)."""

    step: int
    t: float
    bus_numbers: np.ndarray
    bus_v: np.ndarray
    bus_theta: np.ndarray
    delta: np.ndarray
    omega: np.ndarray
    p_e: np.ndarray
    q_e: np.ndarray
    e_q_prime: np.ndarray
    e_d_prime: np.ndarray
    e_fd: np.ndarray
    v_t: np.ndarray
    theta_t: np.ndarray  # terminal bus angle per machine
    u: np.ndarray
    active_event: str


def _make_exciter_groups(data, sc: Scenario) -> list[ExciterGroup]:
    """One exciter bank per exciter type, over the units whose IEEE exciter takes part: every
    unit with avr_summing, with controller_es the units whose controller kind acts beside
    the exciter (kind none, and plug-in kinds that say so: Scenario.keeps_exciter)."""
    if sc.exciter_input not in WITH_EXCITERS or sc.machine_model == "classical":
        return []
    keeps = [sc.exciter_input == "avr_summing" or sc.keeps_exciter(j)
             for j in range(len(data))]
    groups = []
    for kind in sorted({k for k in data.exciter if k != "none"}):
        units = np.array([j for j, k in enumerate(data.exciter) if k == kind and keeps[j]],
                         dtype=int)
        if not len(units):
            continue
        bank = make_exciter_bank(kind, [data.exciter_params[j] for j in units])
        groups.append(ExciterGroup(bank=bank, units=units))
    return groups


def initial_machines(case: Case, dyn: MachineData, pf: PowerFlowResult, machine_model: str
                     ) -> tuple[MachineBank | GenrouBank, MachineInit]:
    """The machines and their initial state at the power flow's operating point."""
    rows = case.bus_rows(dyn.bus)
    s_gen = pf.pg[dyn.gen_rows] + 1j * pf.qg[dyn.gen_rows]
    if machine_model == "genrou":
        if dyn.genrou is None:
            raise ValueError(f"machine_model genrou needs GENROU data (a dyr file), not "
                             f"{dyn.source}")
        bank = GenrouBank(dyn.genrou, rows)
        d = bank.initialize(pf.v[rows], s_gen)
        return bank, MachineInit(delta=d["delta"], ed_p=d["ed_p"], eq_p=d["eq_p"],
                                 efd=d["efd"], pm=d["pm"],
                                 extra=np.concatenate([d["psi_kd"], d["psi_kq"]]))
    machines = MachineBank(dyn, rows, classical=machine_model == "classical")
    return machines, machines.initialize(pf.v[rows], s_gen)


def _make_governor_groups(dyn: MachineData) -> list[GovernorGroup]:
    """The units' governors (a dyr file's): one TGOV1 bank, one IEEEG1 bank."""
    groups = []
    if dyn.tgov1 is not None and dyn.governor_units is not None and len(dyn.governor_units):
        groups.append(GovernorGroup(bank=Tgov1Bank(dyn.tgov1), units=dyn.governor_units.copy()))
    if dyn.ieeeg1 is not None and dyn.ieeeg1_units is not None and len(dyn.ieeeg1_units):
        groups.append(GovernorGroup(bank=Ieeeg1Bank(dyn.ieeeg1), units=dyn.ieeeg1_units.copy()))
    return groups


def _make_stabilizer_groups(dyn: MachineData) -> list[StabilizerGroup]:
    """The units' stabilizers (a dyr file's), one bank per model."""
    groups = []
    for kind, (units, params) in sorted((dyn.stabilizers or {}).items()):
        names = [f"at bus {dyn.bus[j]} ({dyn.source}:{int(p['line'])})"
                 for j, p in zip(units, params, strict=True)]
        bank = STABILIZER_BANKS[kind](params, np.array([p["SN_SB"] for p in params]), names)
        groups.append(StabilizerGroup(bank=bank, units=units.copy()))
    return groups


def scenario_case(case: str | CaseSpec, load_scale: float = 1.0) -> Case:
    """The scenario's case at its loading (Case.with_load_scale)."""
    c = load_case(case)
    return c if load_scale == 1.0 else c.with_load_scale(load_scale)


@cache
def unit_field_limits(case: str | CaseSpec, dynamics: str, machine_model: str,
                      load_scale: float = 1.0) -> tuple[tuple[float, float], ...]:
    """Each unit's (floor, ceiling) of its field voltage (spm_sim.exciters
    field_voltage_limits) at the case's operating point; (nan, nan) without an exciter.
    A unit's own data: its controller may use them (aec_node.controllers)."""
    c = scenario_case(case, load_scale)
    dyn = case_machine_data(case, dynamics)
    _, init = initial_machines(c, dyn, run_power_flow(c), machine_model)
    return tuple(field_voltage_limits(dyn.exciter[j], dyn.exciter_params[j], float(init.efd[j]))
                 for j in range(len(dyn)))


class Simulator:
    """One scenario's DAE, advanced one control period at a time."""

    def __init__(self, scenario: Scenario | str):
        if not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        self.scenario = sc = scenario
        self.case = scenario_case(sc.case, sc.load_scale)
        for note in self.case.notes:  # what the case reader ignored or approximated
            log.info("case %s: %s", self.case.name, note)
        self.dyn = load_dynamics(sc.dynamics, self.case, isinstance(sc.case, CaseSpec)
                                 and sc.case.drop_unsupported)
        self.pf = run_power_flow(self.case)
        case, pf, dyn = self.case, self.pf, self.dyn
        self.m = len(dyn)
        self.bus_numbers = case.bus_numbers
        self.machine_buses = dyn.bus.copy()
        bus_rows = case.bus_rows(dyn.bus)
        self.machines, init = initial_machines(case, dyn, pf, sc.machine_model)
        v = pf.v
        self.loads = LoadModel.from_spec(sc.load_model, pf.pd, pf.qd, pf.vm)
        self.net = NetworkState(case)
        self.net.load_shunt = self.loads.shunt()
        groups = _make_exciter_groups(dyn, sc)
        self.model = SPMModel(self.machines, case.n_bus, self.net.ybus(), self.loads,
                              sc.exciter_input, init.efd, init.pm, groups,
                              _make_governor_groups(dyn), _make_stabilizer_groups(dyn))
        m = self.m
        x = np.zeros(self.model.nx)
        x[:m] = init.delta
        x[2 * m:3 * m] = init.ed_p
        x[3 * m:4 * m] = init.eq_p
        if init.extra is not None:
            x[4 * m:4 * m + len(init.extra)] = init.extra
        for gov in self.model.governors:
            x[gov.offset: gov.offset + gov.bank.n_states] = gov.bank.initialize(
                init.pm[gov.units])
        vt0 = pf.vm[bus_rows]
        ifd0 = init.efd  # I_fd = E_fd in steady state (air-gap-line base)
        y = np.concatenate([v.real, v.imag])
        for grp in self.model.groups:
            kw = {}
            if getattr(grp.bank, "stator_input", False):  # ESST3A's compound source
                kw["stator"] = self.model.stator_inputs(self.model.stator(x, y), x, y,
                                                        grp.units)[1]
            x[grp.offset: grp.offset + grp.bank.n_states] = grp.bank.initialize(
                init.efd[grp.units], vt0[grp.units], ifd0[grp.units], **kw)
        te0 = self.model.stator(x, y).te if self.model.stabilizers else None
        for stab in self.model.stabilizers:  # steady at ω = 0 and the machines' τ_e0
            x[stab.offset: stab.offset + stab.bank.n_states] = stab.bank.initialize(
                np.zeros(len(stab.units)), te0[stab.units])
        self.x, self.y = x, y
        self.init = init
        solver_cfg = sc.solver
        self.solver = TrapezoidalSolver(self.model, tol=float(solver_cfg.get("tol", 1e-9)),
                                        max_iter=int(solver_cfg.get("max_iter", 25)),
                                        linear=str(solver_cfg.get("linear", DEFAULT_LU)))
        self.max_angle_deviation = float(solver_cfg.get("max_angle_deviation",
                                                        DEFAULT_MAX_ANGLE_DEVIATION))
        self._check_operating_point(x, init.efd)
        self.f = self.model.residual(x, y)[0]
        self._f_at = (x, y)  # self.f is f at these very arrays and the held input
        self.step_index = 0
        self.t = 0.0
        self._events: list[Event] = list(sc.events)
        self._next_event = 0
        self.applied_events: list[tuple[float, Event]] = []
        self._h = sc.h
        self._sub = sc.substeps
        self._u = np.zeros(m)
        # _outputs() of the state (x, y, the held input) in _present_state
        self._present_outputs: dict[str, np.ndarray] | None = None
        self._present_state: tuple[np.ndarray, ...] = ()
        self._active_event: str | None = None  # active_event()
        self.diverged: SimulationDiverged | None = None  # set once; the state stays the last good
        self.initial_mismatch = float(np.max(np.abs(np.concatenate(
            [self.f, self.model.residual(x, y)[1]]))))
        log.info("initialized %s: %d machines, %d states, max |f|,|g| at t=0: %.2e, sparse LU "
                 "%s", sc.name, m, self.model.nx, self.initial_mismatch, self.solver.linear)

    # -- queries ------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.step_index >= self.scenario.n_samples

    @property
    def n_machines(self) -> int:
        return self.m

    def machine_params(self, j: int) -> MachineParams:
        """Nominal parameters of machine j (0-based) on the system base, as the machine
        model uses them (spm_sim.dynamics.nominal_params)."""
        return nominal_params(self.dyn, j, self.scenario.machine_model)

    def _outputs(self) -> dict[str, np.ndarray]:
        """The plant's outputs at the present state, computed once per state: a step's
        measurements and its snapshot read the same. A state is its x and y arrays (and the
        held input): advance() makes new ones (its input is always a new array), and so does
        whoever sets x or y (the small-signal tests do); a state is never changed in place."""
        key = (self.x, self.y, self.model.u)
        if self._present_outputs is None or any(
                a is not b for a, b in zip(key, self._present_state, strict=True)):
            self._present_outputs = self.model.outputs(self.x, self.y)
            self._present_state = key
        return self._present_outputs

    def bus_voltages(self) -> tuple[np.ndarray, np.ndarray]:
        nb = self.case.n_bus
        vr, vi = self.y[:nb], self.y[nb:]
        return np.hypot(vr, vi), np.arctan2(vi, vr)

    def measurements(self) -> MeasurementSet:
        out = self._outputs()
        m = self.m
        delta, omega = self.x[:m], self.x[m:2 * m]
        rel = np.angle(np.exp(1j * (delta - out["theta"])))
        return MeasurementSet(step=self.step_index, t=self.t, buses=self.machine_buses.copy(),
                              v_t=out["vt"], delta_rel=rel, omega=omega.copy(),
                              p_e=out["pe"], q_e=out["qe"],
                              e_q_prime=self.x[3 * m:4 * m].copy(), e_fd=out["efd"])

    def snapshot(self) -> Snapshot:
        out = self._outputs()
        vm, va = self.bus_voltages()
        m = self.m
        return Snapshot(step=self.step_index, t=self.t, bus_numbers=self.bus_numbers.copy(),
                        bus_v=vm, bus_theta=va, delta=self.x[:m].copy(),
                        omega=self.x[m:2 * m].copy(), p_e=out["pe"], q_e=out["qe"],
                        e_q_prime=self.x[3 * m:4 * m].copy(),
                        e_d_prime=self.x[2 * m:3 * m].copy(), e_fd=out["efd"], v_t=out["vt"],
                        theta_t=out["theta"], u=self._u.copy(),
                        active_event=self.active_event())

    def active_event(self) -> str:
        """Disturbances in force now (fault shunts, lines out), '' if none."""
        if self._active_event is None:  # the network changes only when an event is applied
            self._active_event = self._disturbances()
        return self._active_event

    def _disturbances(self) -> str:
        parts = [f"bus_fault@{self.bus_numbers[b]}" for b in self.net.faulted_buses()]
        out = np.flatnonzero((self.net.branch_status == 0) & (self.case.branch["BR_STATUS"] != 0))
        f = self.case.branch["F_BUS"].astype(int)
        t = self.case.branch["T_BUS"].astype(int)
        parts += [f"line_out@{f[r]}-{t[r]}" for r in out]
        parts += [f"gen_trip@{name}" for name in machine_names(self.tripped_machines())]
        return ",".join(parts)

    def tripped_machines(self) -> list[int]:
        """0-based indices of the units a gen_trip event has taken out."""
        return np.flatnonzero(~self.model.online).tolist()

    # -- stepping -----------------------------------------------------------------------
    def advance(self, u: np.ndarray | None = None) -> None:
        """Hold u over one control period (several steps of h), then t += dt_control."""
        if self.done:
            raise RuntimeError(f"scenario {self.scenario.name} already at t_end")
        if self.diverged is not None:
            raise RuntimeError(f"scenario {self.scenario.name} diverged earlier: "
                               f"{self.diverged}")
        u = np.zeros(self.m) if u is None else np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (self.m,) or not np.all(np.isfinite(u)):
            raise ValueError(f"u must be {self.m} finite values, got shape {u.shape}")
        x, y = self.x, self.y
        if np.array_equal(u, self._u) and self._f_at[0] is x and self._f_at[1] is y:
            f = self.f  # the same input at the same state: f is the last step's
        else:
            f = None
        self._u = u.copy()
        self.model.u = self._u
        if f is None:  # u (or the state, set from outside) changed: f at the held input
            f = self.model.residual(x, y)[0]
        k = self.step_index
        dt, h, n_sub = self.scenario.dt_control, self._h, self._sub
        t_a = self.t
        try:
            for i in range(n_sub):
                t_b = k * dt + (i + 1) * h
                for ev in self._due_events(t_a, t_b, inside=True):
                    x, y, f = self._step(x, y, f, ev.t - t_a)
                    t_a = ev.t
                    x, y, f = self._apply(ev, x, y)
                x, y, f = self._step(x, y, f, t_b - t_a)
                t_a = t_b
                for ev in self._due_events(t_a, t_a, inside=False):
                    x, y, f = self._apply(ev, x, y)
                self._check_synchronism(x, t_a)
        except NewtonError as exc:
            self.diverged = SimulationDiverged(t_a, self._worst_machines(x),
                                               f"Newton failure: {exc}")
            raise self.diverged from exc
        except SimulationDiverged as exc:
            self.diverged = exc
            raise
        self.x, self.y, self.f = x, y, f
        self._f_at = (x, y)
        self.step_index = k + 1
        self.t = (k + 1) * dt

    def _due_events(self, t_a: float, t_b: float, inside: bool) -> list[Event]:
        eps = 1e-9 * max(1.0, t_b)
        due = []
        while self._next_event < len(self._events):
            ev = self._events[self._next_event]
            if inside and not (t_a + eps < ev.t < t_b - eps):
                break
            if not inside and ev.t > t_b + eps:
                break
            due.append(ev)
            self._next_event += 1
        return due

    def _step(self, x, y, f, h):
        x, y, f = self.solver.step(x, y, f, h)
        if self.model.groups:
            changed = False
            ifd = self.model.field_current_at(x, y)  # I_fd and V_t alone, not every output
            vt = np.hypot(*self.model.terminal(y))
            frozen = self.model.frozen_states
            for grp in self.model.groups:
                sl = slice(grp.offset, grp.offset + grp.bank.n_states)
                xc = grp.bank.clamp(x[sl], ifd[grp.units], vt[grp.units])
                xc = np.where(frozen[sl], x[sl], xc)  # a tripped unit's states stay put
                if not np.array_equal(xc, x[sl]):
                    x[sl] = xc
                    changed = True
            if changed:
                f = self.model.residual(x, y)[0]
        return x, y, f

    def _apply(self, ev: Event, x, y):
        apply_event(ev, self.case, self.net, self.loads, trip=lambda j: self.model.trip(j, x, y))
        self.model.set_network(self.net.ybus())
        self.solver.invalidate()
        y = self.solver.solve_algebraic(x, y)
        self.applied_events.append((ev.t, ev))
        self._active_event = None
        log.info("applied %s", ev.describe())
        return x, y, self.model.residual(x, y)[0]

    def _coi_deviation(self, x: np.ndarray) -> np.ndarray:
        """δ_j - δ_COI over the units in service (0 for tripped ones)."""
        delta = x[: self.m]
        on = self.model.online
        h = self.machines.H * on
        return np.where(on, delta - np.sum(h * delta) / np.sum(h), 0.0)

    def _check_operating_point(self, x: np.ndarray, efd0: np.ndarray) -> None:
        """A power flow the machines cannot hold is an input error, said before any step
        (the first step would stop it as a loss of synchronism): a unit that would start
        beyond max_angle_deviation from the centre of inertia. A reversed steady field
        (E_fd0 < 0: the unit absorbs more reactive power than its data allow at zero field)
        is said too, as a warning."""
        sc = self.scenario
        where = f"{sc.name} (case {sc.case}" + (
            f", load_scale {sc.load_scale:g})" if sc.load_scale != 1.0 else ")")
        dev = np.abs(self._coi_deviation(x))
        bad = np.flatnonzero(dev > self.max_angle_deviation)
        if len(bad):
            j = int(bad[np.argmax(dev[bad])])
            raise ValueError(
                f"{where}: at the power flow, {machine_names([j])[0]} (bus "
                f"{int(self.machine_buses[j])}) would start {dev[j]:.2f} rad from the centre "
                f"of inertia (E_fd0 = {efd0[j]:.2f} pu): no operating point these machines "
                f"can hold (units beyond {self.max_angle_deviation:.2f} rad: {len(bad)})")
        reversed_field = np.flatnonzero(efd0 < 0.0)
        if len(reversed_field):
            log.warning("%s: %d units start with a reversed field (E_fd0 < 0), the lowest "
                        "%s at %.2f pu", where, len(reversed_field),
                        machine_names([int(np.argmin(efd0))])[0], float(np.min(efd0)))

    def _check_synchronism(self, x: np.ndarray, t: float) -> None:
        if not np.all(np.isfinite(x)):
            raise SimulationDiverged(t, self._worst_machines(x), "non-finite state")
        dev = np.abs(self._coi_deviation(x))
        bad = np.flatnonzero(dev > self.max_angle_deviation)
        if len(bad):
            raise SimulationDiverged(t, bad[np.argsort(-dev[bad])].tolist(),
                                     f"loss of synchronism: rotor angle deviates from the "
                                     f"centre of inertia by {dev.max():.2f} rad > "
                                     f"{self.max_angle_deviation:.2f}")

    def _worst_machines(self, x: np.ndarray) -> list[int]:
        dev = np.abs(self._coi_deviation(x))
        dev = np.where(np.isfinite(dev), dev, np.inf)
        return np.argsort(-dev)[:5].tolist()


Controller = Callable[[MeasurementSet], np.ndarray]


def run(scenario: Scenario | str, controller: Controller | None = None,
        controller_kind: str = "") -> Trajectory:
    """Run a scenario offline to t_end, recording every sample (t = 0, dt, ..., t_end): the
    closed loop of the project (aec_node.closed_loop gives it the controllers).

    controller(meas) -> u (len m) is called at every sample; None holds u = 0. A
    SimulationDiverged stops the run: the samples so far are returned with
    trajectory.diverged = {t, machines, reason}.
    """
    sim = Simulator(scenario)
    sc = sim.scenario
    rec = TrajectoryRecorder(sc.n_samples + 1, sim.m, sim.case.n_bus)
    diverged = None
    u = np.zeros(sim.m)
    while True:
        if controller is not None:  # u = 0 held without one: no measurement to build
            u = np.asarray(controller(sim.measurements()), dtype=float)
        rec.record(dataclasses.replace(sim.snapshot(), u=u.copy()))
        if sim.done:
            break
        try:
            sim.advance(u)
        except SimulationDiverged as exc:
            diverged = {"t": exc.t, "machines": exc.machines, "reason": exc.reason}
            log.warning("%s", exc)
            break
    info = {
        "scenario_file": str(sc.source), "case": str(sc.case), "dynamics": sc.dynamics,
        "machine_model": sc.machine_model, "exciter_input": sc.exciter_input,
        "load_model": sc.load_model, "h": sc.h, "dt_control": sc.dt_control, "t_end": sc.t_end,
        "solver": dataclasses.asdict(sim.solver.stats),
        "units": {"angle": "rad", "omega": "rad/s", "power": "pu on 100 MVA",
                  "voltage": "pu", "time": "s"},
    }
    source_text = sc.source.read_text() if sc.source and sc.source.is_file() else ""
    metadata = RunMetadata(scenario_name=sc.name, scenario_yaml=source_text,
                           controller_kind=controller_kind, software_version=software_version())
    return rec.trajectory(sim.bus_numbers, sim.machine_buses, metadata=metadata, info=info,
                          events=[event_record(t, ev, sim.machine_buses)
                                  for t, ev in sim.applied_events],
                          diverged=diverged, final_state="diverged" if diverged else "done",
                          final_message=diverged["reason"] if diverged else "")
