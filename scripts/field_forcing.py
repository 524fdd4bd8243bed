#!/usr/bin/env python3
"""Why the AEC and the RNC once cleared faults sooner than the IEEE exciters, and what field
forcing changes: the field voltage during and right after a fault, with each controller
kind, against the exciters' ceilings.

Usage (from the product's venv):
    .venv/bin/python scripts/field_forcing.py                       # bus 89, 150 ms
    .venv/bin/python scripts/field_forcing.py --bus 10 --clear 0.12 --out docs/tuning

One contingency of the screen (a bolted fault at --bus from 0.2 s, cleared --clear later,
no trip; spm_sim.contingencies, the `bus-faults` set), run offline with the IEEE exciters
alone (none), the AEC and the RNC (config/controllers.yaml or --params), and the AEC within
its |u| <= u_max band alone (limit.mode symmetric, the setting before field forcing), to
1.5 s. Prints, for the first machine to lose synchronism (else the one that swings furthest)
and the machines at the faulted bus, the largest E_fd reached during the fault and the first
0.3 s after it, with the unit's exciter ceiling (AC4C: V_RMAX, the regulator's output limit
with K_C = 0; DC1C: E_FD where the steady exciter reaches V_RMAX, E (K_E + S_E(E)) =
V_RMAX), and writes a figure OUT/field_forcing_bus<B>.png: E_fd of that machine, its u, its
rotor angle from the centre of inertia. The script prints figures and draws; it asserts
nothing.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

from aec_node.settings import read_parameters_file  # noqa: E402
from spm_analysis.damping import coi_relative  # noqa: E402
from spm_analysis.figures import CONTROLLER_COLORS  # noqa: E402
from spm_analysis.outputs import CONTROLLER_LABELS  # noqa: E402
from spm_analysis.screen_task import ScreenOptions, ScreenTask, simulate  # noqa: E402
from spm_sim.contingencies import contingency_set  # noqa: E402
from spm_sim.dynamics import case_machine_data  # noqa: E402
from spm_sim.exciters import make_exciter_bank  # noqa: E402
from spm_sim.interface import machine_names  # noqa: E402
from spm_sim.paths import config_dir  # noqa: E402
from spm_sim.scenario import load_scenario  # noqa: E402

KINDS = ("none", "aec", "rnc")
BAND = "aec_band"  # the AEC with limit.mode symmetric: its |u| <= u_max band alone
T_END = 1.5


def _label(run: str) -> str:
    return "AEC, band" if run == BAND else CONTROLLER_LABELS[run]


def field_ceiling(kind: str, params: dict, efd0: float) -> float:
    """The unit's E_fd ceiling from its exciter data (see the module docstring); the DC1C's
    K_E and saturation as its exciter bank computes them at E_fd0."""
    if kind == "AC4C":
        return float(params["V_RMAX"])
    bank = make_exciter_bank(kind, [params])
    bank.initialize(np.array([efd0]), np.array([1.0]))
    k_e, v_rmax = float(bank.ke[0]), float(bank.params["V_RMAX"][0])

    def excess(e: float) -> float:
        return e * (k_e + float(bank.sat.se(np.array([e]))[0])) - v_rmax
    return float(brentq(excess, efd0, 50.0)) if excess(efd0) < 0 < excess(50.0) else np.nan


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="s2_fault_bus1")
    p.add_argument("--bus", type=int, default=89)
    p.add_argument("--clear", type=float, default=0.15, help="clearing time, s")
    p.add_argument("--params", type=Path, default=config_dir() / "controllers.yaml")
    p.add_argument("--out", type=Path, default=REPO / "docs" / "tuning")
    args = p.parse_args()
    base = load_scenario(args.scenario)
    c = contingency_set("bus-faults", base).select([f"bus_fault:{args.bus}"]).contingencies[0]
    opt = ScreenOptions(t_clear=args.clear, t_end=T_END, cct=False)
    params = read_parameters_file(args.params)
    band = copy.deepcopy(params)  # the AEC within its |u| <= u_max band alone (no forcing)
    band["/**"]["ros__parameters"].setdefault("limit", {})["mode"] = "symmetric"
    runs = {k: simulate(ScreenTask(base, c, k, params, opt), args.clear, T_END) for k in KINDS}
    runs[BAND] = simulate(ScreenTask(base, c, "aec", band, opt), args.clear, T_END)
    data = case_machine_data(base.case, base.dynamics)
    ref = runs["none"]
    lost = [tr.diverged["machines"][0] for tr in runs.values() if tr.diverged]
    rel = coi_relative(runs["aec"].delta, np.asarray(data.H))
    # the first machine to lose synchronism, else the one the AEC run swings furthest
    j = lost[0] if lost else int(np.argmax(np.max(np.abs(rel - rel[0]), axis=0)))
    t0, t1 = opt.t_start, opt.t_start + args.clear
    print(f"Fault at bus {args.bus}, {opt.t_start:g} s, cleared after {args.clear * 1e3:.0f} ms"
          f" ({c.description}); to {T_END:g} s")
    for k, tr in runs.items():
        lost = tr.diverged
        print(f"  {_label(k):10s}: "
              + (f"synchronism lost at {lost['t']:.2f} s "
                 f"({', '.join(machine_names(lost['machines'][:3]))})" if lost else "stable"))
    near = sorted({j, *np.flatnonzero(data.bus == args.bus).tolist()})
    print("Largest E_fd from the fault to 0.3 s after clearing (pu), with the unit's ceiling:")
    for m in near:
        efd0 = float(ref.e_fd[0, m])
        ceiling = field_ceiling(data.exciter[m], data.exciter_params[m], efd0)
        cols = []
        for k, tr in runs.items():
            w = (tr.t >= t0) & (tr.t <= t1 + 0.3)
            cols.append(f"{_label(k)} {np.max(tr.e_fd[w, m]):.2f}")
        print(f"  {machine_names([m])[0]} (bus {data.bus[m]}, {data.exciter[m]}): E_fd0 "
              f"{efd0:.2f}, ceiling {ceiling:.2f}; " + ", ".join(cols))
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 7.2), sharex=True)
    efd0 = float(ref.e_fd[0, j])
    ceiling = field_ceiling(data.exciter[j], data.exciter_params[j], efd0)
    for k, tr in runs.items():
        style = {"color": CONTROLLER_COLORS["aec" if k == BAND else k], "label": _label(k),
                 "ls": ":" if k == BAND else "-"}
        axes[0].plot(tr.t, tr.e_fd[:, j], **style)
        axes[1].plot(tr.t, tr.u[:, j], **style)
        r = coi_relative(tr.delta, np.asarray(data.H))[:, j]
        axes[2].plot(tr.t, np.degrees(r), **style)
    axes[0].axhline(ceiling, color="k", ls="--", lw=0.8, label=f"ceiling {ceiling:.2f}")
    axes[0].axhline(efd0 + 0.1, color="0.5", ls="-.", lw=0.8, label="E_fd0 + 0.1 (the band)")
    axes[2].axhline(180.0, color="k", lw=0.6)
    for ax in axes:
        ax.axvspan(t0, t1, color="0.9")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"E_fd, {machine_names([j])[0]} (pu)")
    axes[1].set_ylabel("u (pu)")
    axes[2].set_ylabel("δ − δ_COI (°)")
    axes[2].set_xlabel("t (s)")
    axes[0].legend(fontsize=8, ncol=2)
    axes[0].set_title(f"Fault at bus {args.bus} cleared after {args.clear * 1e3:.0f} ms")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"field_forcing_bus{args.bus}.png"
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
