"""The paper's four outputs of a run (Section V): S_ω, V_t, Q_e, E_fd per channel, their
references and mean errors; the controllers' labels and order in tables and figures."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spm_analysis.metrics import mean_abs_error, relative_speed
from spm_sim.trajectory import Trajectory
from spm_sim.units import OMEGA_S

CONTROLLER_ORDER = ("aec", "rnc", "none")
CONTROLLER_LABELS = {"aec": "AEC", "rnc": "RNC", "none": "IEEE"}  # none: DC1C/AC4C only


@dataclass(frozen=True)
class OutputSeries:
    """One output of one run: channel responses, their reference and mean error."""

    name: str
    t: np.ndarray
    x: np.ndarray  # (n, channels)
    ref: np.ndarray  # (channels,)
    mean_error: np.ndarray  # (n,)


def run_outputs(run: Trajectory, omega_s: float = OMEGA_S) -> dict[str, OutputSeries]:
    """S_ω_j = ω_j/ω_s (reference 0), bus V, Q_e, E_fd (reference: first sample). The
    machines' mean errors are over the units in service at each sample: a unit tripped by a
    gen_trip event (its Q_e drops to 0, its ω and E_fd are frozen) is left out from its trip
    on (Trajectory.machines_online); the bus voltages keep every bus."""
    online = run.machines_online()
    raw = {
        "s_omega": (relative_speed(run.omega, omega_s), np.zeros(run.n_machines), online),
        "v_t": (run.bus_v, run.bus_v[0], None),
        "q_e": (run.q_e, run.q_e[0], online),
        "e_fd": (run.e_fd, run.e_fd[0], online),
    }
    return {
        name: OutputSeries(name, run.t, x, ref, mean_abs_error(x, ref, on))
        for name, (x, ref, on) in raw.items()
    }
