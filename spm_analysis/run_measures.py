"""Measures of one run beyond the paper's indices: damping, synchronism, control effort.

- Damping (spm_analysis.damping.damping_summary): modes, envelope decay rate σ_env and
  settling time of the machines' speeds relative to their centre of inertia (COI), from the
  last event on; needs at least MIN_DAMPING_WINDOW_S of free response. COI weights: the
  inertia constants H of the machine data the run's scenario names. A unit tripped by a
  gen_trip event is left out of the COI, the damping and the synchronism measures from its
  trip on (Trajectory.machines_online): its frozen rotor would otherwise drift away from the
  COI, whose frequency itself drifts after a trip (no governors).
- Synchronism: the largest |δ_j - δ_COI| over the run, against π (the simulator's own
  loss-of-synchronism test).
- Time means over the run of the paper's mean errors S_ω^n, V_t^n, Q_e^n, E_fd^n (Q_e^n and
  E_fd^n are the control effort).
- Over-voltage: the largest rise of a bus voltage above its pre-disturbance value after the
  last event, pu.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from spm_analysis.damping import DampingSummary, damping_summary, max_coi_angle_deviation
from spm_analysis.outputs import run_outputs
from spm_sim.dynamics import case_machine_data
from spm_sim.scenario import case_from_document
from spm_sim.trajectory import Trajectory

_LOG = logging.getLogger(__name__)

MIN_DAMPING_WINDOW_S = 2.0  # a modal fit needs about two periods of the 0.5-1 Hz modes
SETTLING_BAND = 0.05  # settling: within 5 % of the post-event peak of |ω_j - ω_COI|
SYNC_LIMIT = math.pi  # rad, |δ_j - δ_COI| beyond it: synchronism lost


def machine_inertia(run: Trajectory) -> tuple[np.ndarray, str | None]:
    """The machines' inertia constants H (COI weights) from the machine data the run's
    scenario names; equal weights, with the reason, when there are none to be had."""
    case = run.metadata.scenario_value("case")
    dynamics = run.metadata.scenario_value("dynamics")
    if case and dynamics:
        try:
            # the scenario's case as its file holds it: a name, a path or a mapping
            spec = case_from_document(case) if isinstance(case, dict) else str(case)
            h = np.asarray(case_machine_data(spec, str(dynamics)).H, dtype=float)
        except (OSError, ValueError) as exc:
            return np.ones(run.n_machines), f"COI with equal weights: machine data not read ({exc})"
        if h.shape == (run.n_machines,):
            return h, None
        return np.ones(run.n_machines), (
            f"COI with equal weights: {case}/{dynamics} has {h.size} machines, the run "
            f"{run.n_machines}")
    return np.ones(run.n_machines), "COI with equal weights: the recording names no machine data"


def run_damping(run: Trajectory, n_finite: int, weights: np.ndarray
                ) -> tuple[DampingSummary | None, str | None]:
    """Damping of the run's free response after its last event (None, why: too short)."""
    _, t_last = run.event_times()
    t = run.t[:n_finite]
    if len(t) < 2:
        return None, "no finite samples"
    t_start = float(t[0]) if t_last is None else float(t_last)
    if t[-1] - t_start < MIN_DAMPING_WINDOW_S:
        return None, (f"damping not estimated: {t[-1] - t_start:.2g} s after the last event "
                      f"(needs {MIN_DAMPING_WINDOW_S:g} s)")
    try:
        return damping_summary(t, run.omega[:n_finite], run.delta[:n_finite], weights,
                               t_start, relative_band=SETTLING_BAND, sync_limit=SYNC_LIMIT,
                               online=run.machines_online()[:n_finite]), None
    except ValueError as exc:  # e.g. snapshots missing: not uniformly sampled
        return None, f"damping not estimated: {exc}"


def max_angle_deviation(run: Trajectory, n_finite: int, weights: np.ndarray) -> float:
    """max |δ_j - δ_COI| over the finite part of the run, rad."""
    if n_finite < 1:
        return math.nan
    return max_coi_angle_deviation(run.delta[:n_finite], weights,
                                   run.machines_online()[:n_finite])


def time_means(run: Trajectory, n_finite: int) -> dict[str, float]:
    """Output -> time mean of its mean error over the (finite part of the) run."""
    return {name: float(np.mean(series.mean_error[:n_finite])) if n_finite else math.nan
            for name, series in run_outputs(run).items()}


def max_overvoltage(run: Trajectory, n_finite: int) -> float:
    """Largest max_l (V_l(t) - V_l0) after the last event, pu (0 if no bus rises)."""
    _, t_last = run.event_times()
    v = run.bus_v[:n_finite]
    if len(v) < 2:
        return math.nan
    after = run.t[:n_finite] >= (t_last if t_last is not None else run.t[0]) - 1e-9
    return max(0.0, float(np.max(v[after] - v[0])))
