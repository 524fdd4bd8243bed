"""Closed-loop small-signal model: the plant's linearization (spm_sim.small_signal) with every
machine's own controller (aec | rnc | none), its internal states included.

Each controller is linearized through its ROS-free API (``LocalController.update`` on a
``LocalMeasurement``) by central differences about the operating point: machine j's controller
is a map (ξ_k, meas_k) -> (u_k, ξ_k+1) with ξ its internal state. Per machine
    Δu_k = K_m Δmeas_k + K_ξ Δξ_k,    Δξ_k+1 = G_ξ Δξ_k + G_m Δmeas_k.
Step: FD_REL_STEP · max(1, |value|) per input (central differences: truncation ~step², the
laws are smooth at the equilibrium; rounding ~1e-16/step). Internal states: what each controller's
``internal_state()`` gives (aec_node.base): the AEC's adaptive estimates ϑ̂ (5 per machine),
a plug-in kind's own states; the RNC (a static feedback-linearizing law) and "none" have
none.

Continuous law: dξ/dt = (G_ξ - I)/dt Δξ + G_m/dt Δmeas, which is the adaptive laws'
right-hand side exactly (the AEC integrates them by forward Euler over one period,
aec_node/aec.py), and u = K_m meas + K_ξ ξ applied without delay:
    d[Δx; Δξ]/dt = A_cl [Δx; Δξ].
Sampled-data law at the controller period dt with u held between samples (the real loop):
    [Δx; Δξ]_k+1 = M [Δx; Δξ]_k,  Φ, Γ = the plant's discretization over dt (exact zero-order
hold, or the simulator's own trapezoid steps for checks against the simulator);
eigenvalues z inside the unit circle <=> stable, s = ln(z)/dt their s-plane equivalents.
Δmeas = C Δx + D Δu; D (u straight to the E_fd measurement) meets K_m only through the E_fd
column, which none of the controllers reads (checked: a loop through it would be algebraic).

At the power-flow equilibrium Ẽ_q = 0 and the AEC's regressor Y = 0, so its adaptive laws
dϑ̂/dt = Γ Ẽ_q Y are quadratic in the deviations: to first order ϑ̂ does not move and does not
act (5 eigenvalues at 0 per machine, z = 1), and u = -(ϑ̂0·ΔY + c1 ΔẼ_q).
"""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from aec_node.base import LocalController
from aec_node.closed_loop import ControllerBank
from spm_sim.interface import STATUS_OK, MachineId
from spm_sim.measurement import LocalMeasurement
from spm_sim.small_signal import (
    DENSE_MAX_STATES,
    MEASUREMENT_QUANTITIES,
    N_MEAS,
    ModalResult,
    PlantLinearization,
    StateInfo,
    discretize,
    modal_analysis,
)

log = logging.getLogger(__name__)

FD_REL_STEP = 1e-6
EFD_COLUMN = MEASUREMENT_QUANTITIES.index("e_fd")


def build_controllers(sim, params_file: str | Path) -> list[LocalController]:
    """One controller per machine as the launcher configures the nodes (its section of the
    parameters file, the scenario's kinds: give the simulator a scenario with the kinds
    wanted, the plant depends on them). Each captures the simulator's current point as its
    equilibrium."""
    meas = sim.measurements()
    controllers = ControllerBank.build(sim.scenario, params_file).controllers
    for j, ctrl in enumerate(controllers):
        if ctrl.needs_equilibrium and ctrl.equilibrium is None:
            ctrl.capture_equilibrium(meas.local(j))
    return controllers


def controller_state(ctrl: LocalController) -> np.ndarray:
    """The controller's internal state ξ (empty for static laws)."""
    return np.array(ctrl.internal_state(), dtype=float).reshape(-1)


def _with_state(ctrl: LocalController, xi: np.ndarray) -> LocalController:
    c = copy.deepcopy(ctrl)
    if len(xi):
        c.set_internal_state(np.array(xi, dtype=float))
    return c


@dataclass
class ControllerLinearization:
    """Stacked over machines: Δu = K_m Δmeas + K_ξ Δξ, Δξ+ = G_ξ Δξ + G_m Δmeas."""

    k_meas: np.ndarray  # (m, N_MEAS m)
    k_state: np.ndarray  # (m, n_ξ)
    g_meas: np.ndarray  # (n_ξ, N_MEAS m)
    g_state: np.ndarray  # (n_ξ, n_ξ)
    states: StateInfo
    kinds: list[str]
    dt: float
    seconds: float


def _evaluate(ctrl: LocalController, xi: np.ndarray, m0: LocalMeasurement, values: np.ndarray,
              step: int) -> tuple[float, np.ndarray]:
    c = _with_state(ctrl, xi)
    m = replace(m0, step=step, **dict(zip(MEASUREMENT_QUANTITIES, values.tolist(),
                                          strict=True)))
    u, status = c.update(m)
    if status != STATUS_OK:
        raise ValueError(f"{c.kind} controller of machine {m0.machine_index} answered status "
                         f"{status} at the linearization point (rejected input or no "
                         f"equilibrium): it cannot be linearized there")
    return float(u), controller_state(c)


def linearize_controllers(controllers: list[LocalController], meas_set, dt: float
                          ) -> ControllerLinearization:
    """Central-difference Jacobians of every controller's update at the sample ``meas_set``
    (spm_sim.measurement.MeasurementSet) and the controllers' current internal states."""
    t0 = time.perf_counter()
    m = len(controllers)
    xis = [controller_state(c) for c in controllers]
    offsets = np.concatenate([[0], np.cumsum([len(x) for x in xis])]).astype(int)
    n_xi = int(offsets[-1])
    k_meas = np.zeros((m, N_MEAS * m))
    k_state = np.zeros((m, n_xi))
    g_meas = np.zeros((n_xi, N_MEAS * m))
    g_state = np.zeros((n_xi, n_xi))
    names: list[str] = []
    machine: list[int] = []
    step = -1_000_000  # sample numbers never used by a run: no cached answer is reused
    for j, (ctrl, first, end) in enumerate(zip(controllers, offsets[:-1], offsets[1:],
                                                strict=True)):
        m0 = meas_set.local(j)
        v0 = np.array([getattr(m0, q) for q in MEASUREMENT_QUANTITIES], dtype=float)
        xi0 = xis[j]
        sl = slice(first, end)
        cols = slice(N_MEAS * j, N_MEAS * j + N_MEAS)
        n_j = len(xi0)
        label = ctrl.state_label or "state"
        machine_id = int(MachineId.from_position(j))
        names += [f"{ctrl.kind}.{label}{i + 1}[{machine_id}]" for i in range(n_j)]
        machine += [j] * n_j
        for i in range(N_MEAS + n_j):
            on_meas = i < N_MEAS
            base = v0[i] if on_meas else xi0[i - N_MEAS]
            h = FD_REL_STEP * max(1.0, abs(base))
            res = []
            for sign in (1.0, -1.0):
                v, xi = v0.copy(), xi0.copy()
                if on_meas:
                    v[i] += sign * h
                else:
                    xi[i - N_MEAS] += sign * h
                step -= 1
                res.append(_evaluate(ctrl, xi, m0, v, step))
            du = (res[0][0] - res[1][0]) / (2 * h)
            dxi = (res[0][1] - res[1][1]) / (2 * h)
            if on_meas:
                k_meas[j, cols.start + i] = du
                g_meas[sl, cols.start + i] = dxi
            else:
                k_state[j, offsets[j] + i - N_MEAS] = du
                g_state[sl, offsets[j] + i - N_MEAS] = dxi
    if np.any(k_meas[:, EFD_COLUMN::N_MEAS] != 0.0) or np.any(g_meas[:, EFD_COLUMN::N_MEAS]):
        raise NotImplementedError("a controller reads E_fd: with E_fd = E_fd0 + u that is an "
                                  "algebraic loop this linearization does not close")
    seconds = time.perf_counter() - t0
    log.info("linearized %d controllers (%d internal states) in %.3f s", m, n_xi, seconds)
    states = StateInfo(names, np.asarray(machine, dtype=int), ["controller"] * n_xi)
    return ControllerLinearization(k_meas, k_state, g_meas, g_state, states,
                                   [c.kind for c in controllers], dt, seconds)


@dataclass
class ClosedLoop:
    plant: PlantLinearization
    ctrl: ControllerLinearization

    @property
    def states(self) -> StateInfo:
        return self.plant.states.extended(self.ctrl.states)

    def _feedback(self) -> tuple[np.ndarray, np.ndarray]:
        """u = L_x Δx + L_ξ Δξ (the E_fd feedthrough does not meet K_m, checked)."""
        p, c = self.plant, self.ctrl
        return c.k_meas @ p.c, c.k_state

    def continuous(self) -> np.ndarray:
        p, c = self.plant, self.ctrl
        l_x, l_xi = self._feedback()
        rate_x = c.g_meas @ p.c / c.dt
        rate_xi = (c.g_state - np.eye(len(c.g_state))) / c.dt
        top = np.hstack([p.a + p.b @ l_x, p.b @ l_xi])
        bottom = np.hstack([rate_x + c.g_meas @ p.d @ l_x / c.dt,
                            rate_xi + c.g_meas @ p.d @ l_xi / c.dt])
        return np.vstack([top, bottom])

    def sampled(self, method: str = "zoh", substeps: int = 1) -> np.ndarray:
        p, c = self.plant, self.ctrl
        phi, gam = discretize(p.a, p.b, c.dt, method, substeps)
        l_x, l_xi = self._feedback()
        top = np.hstack([phi + gam @ l_x, gam @ l_xi])
        bottom = np.hstack([c.g_meas @ (p.c + p.d @ l_x), c.g_state + c.g_meas @ p.d @ l_xi])
        return np.vstack([top, bottom])


def closed_loop(sim, plant: PlantLinearization, controllers: list[LocalController]
                ) -> ClosedLoop:
    ctrl = linearize_controllers(controllers, sim.measurements(), sim.scenario.dt_control)
    return ClosedLoop(plant, ctrl)


@dataclass
class ClosedLoopModes:
    continuous: ModalResult
    sampled: ModalResult | None
    seconds_matrices: float


def analyze(loop: ClosedLoop, sampled: bool = True, method: str = "auto",
            discretization: str = "zoh") -> ClosedLoopModes:
    """Modal analysis of the continuous closed loop (and of the sampled-data one).

    Shift-invert (``method`` "sparse", or a plant linearized without its dense A) applies to
    the plant alone: without controller states or feedback A_cl is the plant's A. The
    sampled loop needs the dense A (its zero-order hold is an expm)."""
    p = loop.plant
    states = loop.states
    open_loop = not len(loop.ctrl.states) and not np.any(loop.ctrl.k_meas)
    if method == "sparse" or p.a is None:
        if not open_loop:
            raise ValueError("shift-invert (--method sparse) works on the plant alone "
                             "(controller none); the closed loop with controllers is dense, "
                             f"at most {DENSE_MAX_STATES} states")
        cont = modal_analysis(None, states, p.n_machines, p.machine_buses, method="sparse",
                              shift_invert=p.shift_invert_system())
        if sampled:
            log.info("sampled loop skipped: its zero-order hold needs the dense A")
        return ClosedLoopModes(cont, None, 0.0)
    t0 = time.perf_counter()
    a_cl = loop.continuous()
    seconds = time.perf_counter() - t0
    cont = modal_analysis(a_cl, states, p.n_machines, p.machine_buses, method="dense")
    samp = None
    if sampled:
        t1 = time.perf_counter()
        m_cl = loop.sampled(discretization)
        seconds += time.perf_counter() - t1
        samp = modal_analysis(m_cl, states, p.n_machines, p.machine_buses, dt=loop.ctrl.dt,
                              method="dense")
        samp.extra["discretization"] = discretization
    return ClosedLoopModes(cont, samp, seconds)


def describe_zero_block(ctrl: ControllerLinearization) -> str:
    """Plain words for the adaptive states' first-order coupling (see the module docstring)."""
    if not len(ctrl.states):
        return "no controller states"
    coupling = max(float(np.max(np.abs(ctrl.k_state))), float(np.max(np.abs(ctrl.g_meas))))
    drift = float(np.max(np.abs(ctrl.g_state - np.eye(len(ctrl.states)))))
    if coupling == 0.0 and drift == 0.0:
        return (f"{len(ctrl.states)} controller states decoupled to first order (eigenvalues "
                f"at 0, z = 1)")
    return f"{len(ctrl.states)} controller states, coupling up to {coupling:.3g}"

