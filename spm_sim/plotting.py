"""PNG figures of a recorded run (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from spm_sim.results import Results
from spm_sim.units import OMEGA_S

PANELS = {
    "omega": ("S_ω = ω/ω_s (pu)", lambda r: r.machine["omega"] / OMEGA_S),
    "v_t": ("V_t (pu)", lambda r: r.machine["v_t"]),
    "q_e": ("Q_e (pu, 100 MVA)", lambda r: r.machine["q_e"]),
    "e_fd": ("E_fd (pu)", lambda r: r.machine["e_fd"]),
    "p_e": ("P_e (pu, 100 MVA)", lambda r: r.machine["p_e"]),
    "delta_coi": ("δ - δ_COI (rad)", lambda r: r.machine["delta"]
                  - r.machine["delta"].mean(axis=1, keepdims=True)),
    "bus_v": ("bus V (pu)", lambda r: r.bus["bus_v"]),
}


def plot_results(results: Results, path: str | Path,
                 panels: tuple[str, ...] = ("omega", "v_t", "q_e", "e_fd"),
                 title: str | None = None) -> Path:
    """One panel per quantity, every machine (or bus) a line; writes a PNG, returns its path."""
    unknown = [p for p in panels if p not in PANELS]
    if unknown:
        raise ValueError(f"unknown panel(s) {unknown}; known {sorted(PANELS)}")
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.3 * len(panels)), sharex=True,
                             squeeze=False)
    for ax, name in zip(axes[:, 0], panels, strict=True):
        label, get = PANELS[name]
        ax.plot(results.t, np.asarray(get(results)), lw=0.7)
        ax.set_ylabel(label)
        ax.grid(True, lw=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    meta = results.metadata
    heading = title or f"{meta.get('scenario', '')} ({meta.get('machine_model', '')}, " \
                       f"exciter_input={meta.get('exciter_input', '')})"
    if results.diverged:
        heading += f" - diverged at {results.diverged['t']:.2f} s"
    fig.suptitle(heading, fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
