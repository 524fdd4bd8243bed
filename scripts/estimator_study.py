#!/usr/bin/env python3
"""Study: the AEC fed by each E'_q source (plant, algebraic, EKF), with ideal and noisy sensors.

For each scenario (S1-S3) and sensor condition (ideal; the cited standard noise; the noise
plus 20 ms latency and 1 % dropped samples) it runs the project's closed loop
(aec_node.closed_loop, the loop the ROS run reproduces to 1e-9) with the AEC on every machine
fed by each source, plus the IEEE exciters alone as the baseline, with the default parameters
(config/controllers.yaml) and the scenarios' own layout, and records per run:
  * the E'_q the controllers used against the plant's E'_q (and Ẽ_q = E'_q - E'_q0 against the
    plant's, which includes the error of the equilibrium each controller captured): RMS over
    machines and samples, 99th percentile;
  * the paper's indices (spm_analysis.metrics: OS, SSE of the mean errors of S_ω, V_t, E_fd;
    OF of S_ω) and the time mean of E_fd^n;
  * damping: the envelope decay rate σ (1/s, more negative = better damped) of the
    centre-of-inertia-relative speeds (spm_analysis.damping.envelope_decay_rate: ln RMS of
    1 s windows) over the last 8 s, and over 1-6 s after the last event (noisy sensors drive
    a small steady oscillation that flattens the late windows: the last second's RMS is the
    floor);
  * the EKF's outlier, reset and divergence counts, and the samples the controllers rejected.
With noisy sensors also "algebraic/eq10" and "ekf/eq10": the same sources with the equilibrium
taken as the mean of the first 10 samples (equilibrium.samples: 10) instead of one sample.
"noise+latency+params": the same sensors, and every controller's nominal x_d, x'_d 10 % high
and T'_d0 10 % low (PARAMETER_ERROR).
Writes docs/estimators/results.{csv,json,md} and figures (E'_q error over time, E_fd^n).

    .venv/bin/python scripts/estimator_study.py [--scenarios s1_line_outage ...] [--t-end 10]
        [--out docs/estimators]
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt
import numpy as np

from aec_node.closed_loop import ControllerBank
from aec_node.controllers import local_machine_params
from aec_node.settings import load_parameters_file
from spm_analysis import metrics
from spm_analysis.damping import coi_relative, envelope_decay_rate
from spm_sim.dynamics import case_machine_data
from spm_sim.paths import config_dir
from spm_sim.scenario import Scenario, load_scenario
from spm_sim.simulator import run as simulate_loop
from spm_sim.trajectory import Trajectory

LOG = logging.getLogger("estimator_study")
SCENARIOS = ("s1_line_outage", "s2_fault_bus1", "s3_multiple_faults")
ESTIMATORS = ("plant", "algebraic", "ekf")
# with noisy sensors also: the equilibrium as the mean of the first 10 samples (0.1 s, before
# every scenario's first event at 0.2 s) instead of the first sample alone
AVERAGED = ("algebraic/eq10", "ekf/eq10")
CONDITIONS = {
    "ideal": {},
    "noise": {"seed": 1, "noise": "standard"},
    "noise+latency": {"seed": 1, "noise": "standard", "latency_samples": 2,
                      "drop_probability": 0.01},
}
# the controllers' nominal parameters wrong too (the sensors as noise+latency): x_d and x'_d
# 10 % high, T'_d0 10 % low on every machine
PARAMETER_ERROR = {"x_d": 1.1, "x_d_p": 1.1, "T_d0_p": 0.9}
CONDITIONS["noise+latency+params"] = CONDITIONS["noise+latency"]
PARAMS = config_dir() / "controllers.yaml"
EKF_Q: float | None = None  # --ekf-q: the EKF's model-error intensity instead of the default


@dataclass
class StudyRun:
    """One run of the study: its trajectory and the E'_q errors over it."""

    scenario: str
    condition: str
    estimator: str  # "-" for the IEEE exciters alone
    trajectory: Trajectory | None = None
    eq_error: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n, m) used - plant
    eq_tilde_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    h: np.ndarray = field(default_factory=lambda: np.zeros(0))  # inertia (COI weights)
    rejected: int = 0
    ekf: dict = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def diverged(self) -> str:
        d = self.trajectory.diverged if self.trajectory is not None else None
        return f"t={d['t']:.3f} s: {d['reason'][:60]}" if d else ""


def simulate(sc: Scenario, kind: str, estimator: str, condition: str) -> StudyRun:
    settings = load_parameters_file(PARAMS)
    source, _, averaged = estimator.partition("/eq")
    settings = replace(settings, estimator=replace(settings.estimator, kind=source
                                                   if source != "-" else "plant"))
    if averaged:
        settings = replace(settings, equilibrium=replace(settings.equilibrium,
                                                         samples=int(averaged)))
    if EKF_Q is not None:
        settings = replace(settings, ekf=replace(settings.ekf, q_e_q=EKF_Q, q_e_d=EKF_Q))
    errors = PARAMETER_ERROR if condition.endswith("+params") else {}
    sc = sc.with_(controllers={"default": kind})
    bank = ControllerBank.build(
        sc, settings, record=kind == "aec",
        params_of=lambda machine: local_machine_params(sc, machine).scaled(errors))
    run = StudyRun(sc.name, condition, estimator,
                   h=case_machine_data(sc.case, sc.dynamics).H)
    start = time.monotonic()
    run.trajectory = traj = simulate_loop(sc, bank, kind)
    run.wall_s = time.monotonic() - start
    if kind == "aec":  # the E'_q each controller used at each sample, against the plant's
        used = np.array([[d.get("e_q_prime_used", np.nan) for d in per_machine]
                         for per_machine in bank.diagnostics]).T
        eq0 = np.array([c.equilibrium.e_q_prime if c.equilibrium else np.nan
                        for c in bank.controllers])
        n = min(len(used), len(traj.t))
        run.eq_error = used[:n] - traj.e_q_prime[:n]
        run.eq_tilde_error = (used[:n] - eq0) - (traj.e_q_prime[:n] - traj.e_q_prime[0])
    run.rejected = sum(c.rejected_inputs for c in bank.controllers)
    if source == "ekf":
        diags = [c.diagnostics()["estimator"] for c in bank.controllers]
        run.ekf = {k: int(sum(d[k] for d in diags)) for k in ("outliers", "resets",
                                                              "diverged_samples")}
    return run


def decay_rate(run: StudyRun, start: float, stop: float) -> float:
    """Envelope decay σ (1/s) of the COI-relative speeds between start and stop (s)."""
    traj = run.trajectory
    window = (traj.t >= start) & (traj.t <= stop)
    return envelope_decay_rate(traj.t[window], coi_relative(traj.omega[window], run.h))


def summarize(run: StudyRun, sc: Scenario) -> dict[str, object]:
    events = [e.t for e in sc.events]
    first, last = (events[0], events[-1]) if events else (None, None)
    row: dict[str, object] = {"scenario": run.scenario, "condition": run.condition,
                              "estimator": run.estimator, "diverged": run.diverged,
                              "rejected": run.rejected, **run.ekf}
    traj = run.trajectory
    if run.diverged or traj is None or len(traj.t) < 10:
        return row
    if run.eq_error.size:
        after = traj.t[: len(run.eq_error)] >= (first or 0.0)
        err = run.eq_error[after]
        tilde = run.eq_tilde_error[after]
        row.update(eq_rms=float(np.sqrt(np.nanmean(err ** 2))),
                   eq_p99=float(np.nanpercentile(np.abs(err), 99)),
                   eq_tilde_rms=float(np.sqrt(np.nanmean(tilde ** 2))))
    outputs = {"s_omega": metrics.relative_speed(traj.omega), "v_t": traj.bus_v,
               "e_fd": traj.e_fd}
    for name, x in outputs.items():
        ref = np.zeros(x.shape[1]) if name == "s_omega" else x[0]
        idx = metrics.output_indices(traj.t, x, ref, first, last)
        row[f"{name}_os"] = idx.os
        row[f"{name}_sse"] = idx.sse
        if name == "s_omega":
            row["s_omega_of"] = idx.of
    row["e_fd_n_mean"] = float(np.mean(metrics.e_fd_n(traj.e_fd)))
    t_end = float(traj.t[-1])
    row["sigma"] = decay_rate(run, t_end - 8.0, t_end)
    # before the noise-driven floor: 1 s to 6 s after the last event
    row["sigma_early"] = decay_rate(run, (last or 0.0) + 1.0, (last or 0.0) + 6.0)
    tail = traj.t >= t_end - 1.0
    row["speed_floor"] = float(np.sqrt(np.mean(coi_relative(traj.omega[tail], run.h) ** 2)))
    return row


COLUMNS = [("scenario", "scenario", "{}"), ("condition", "sensors", "{}"),
           ("estimator", "E'_q source", "{}"), ("eq_rms", "E'_q err RMS", "{:.2e}"),
           ("eq_p99", "E'_q err p99", "{:.2e}"), ("eq_tilde_rms", "Ẽ_q err RMS", "{:.2e}"),
           ("sigma", "σ 1/s", "{:+.3f}"), ("sigma_early", "σ 1-6 s", "{:+.3f}"),
           ("speed_floor", "ω-ω_COI RMS last 1 s", "{:.1e}"), ("s_omega_os", "S_ω OS", "{:.2e}"),
           ("s_omega_of", "S_ω OF Hz", "{:.2f}"), ("v_t_os", "V_t OS", "{:.4f}"),
           ("v_t_sse", "V_t SSE", "{:.2e}"), ("e_fd_os", "E_fd OS", "{:.3f}"),
           ("e_fd_sse", "E_fd SSE", "{:.2e}"), ("e_fd_n_mean", "mean E_fd^n", "{:.4f}"),
           ("rejected", "rejected", "{}"), ("diverged_samples", "EKF diverged", "{}")]


def cell(row: dict, key: str, fmt: str) -> str:
    if key == "estimator" and row[key] == "-":
        return "IEEE alone (no AEC)"
    value = row.get(key, "")
    if value == "" or value is None:
        return "-" if not row.get("diverged") or key in ("scenario", "condition") else "–"
    if isinstance(value, float) and not np.isfinite(value):
        return "n/a"
    return fmt.format(value)


# the rows docs/estimators.md discusses: ideal sensors, the noisy sensors with each source
SELECTION = [("ideal", "-"), ("ideal", "plant"), ("noise+latency", "plant"),
             ("noise+latency", "algebraic"), ("noise+latency", "ekf"),
             ("noise+latency", "algebraic/eq10"), ("noise+latency", "ekf/eq10"),
             ("noise+latency+params", "algebraic/eq10"), ("noise+latency+params", "ekf/eq10")]


def selection(rows: list[dict]) -> list[dict]:
    chosen = {pair: i for i, pair in enumerate(SELECTION)}
    picked = [r for r in rows if (r["condition"], r["estimator"]) in chosen]
    return sorted(picked, key=lambda r: (r["scenario"], chosen[(r["condition"], r["estimator"])]))


def markdown(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(label for _, label, _ in COLUMNS) + " |",
             "|" + "---|" * len(COLUMNS)]
    for row in rows:
        lines.append("| " + " | ".join(cell(row, k, f) for k, _, f in COLUMNS) + " |")
        if row.get("diverged"):
            lines[-1] += f" simulation diverged {row['diverged']}"
    return "\n".join(lines) + "\n"


def figures(runs: list[StudyRun], out: Path) -> list[Path]:
    paths = []
    for scenario in sorted({r.scenario for r in runs}):
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
        for ax, condition in zip(axes, ("ideal", "noise+latency"), strict=True):
            for r in runs:
                if r.scenario != scenario or r.condition != condition or not r.eq_error.size \
                        or "/" in r.estimator:
                    continue
                ax.semilogy(r.trajectory.t[: len(r.eq_error)],
                            np.nanmean(np.abs(r.eq_error), axis=1) + 1e-12,
                            label=r.estimator, lw=1)
            ax.set_title(f"{scenario}, {condition} sensors")
            ax.set_xlabel("t (s)")
            ax.grid(True, which="both", alpha=0.3)
        axes[0].set_ylabel("mean |E'_q used - E'_q plant| (pu)")
        axes[1].legend()
        fig.tight_layout()
        path = out / f"{scenario}_eq_error.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, scenario in zip(axes, SCENARIOS, strict=False):
        for r in runs:
            if r.scenario == scenario and r.condition == "noise+latency" and r.estimator != "-" \
                    and "/" not in r.estimator and not r.diverged:
                ax.plot(r.trajectory.t, metrics.e_fd_n(r.trajectory.e_fd), label=r.estimator,
                        lw=0.8)
            if r.scenario == scenario and r.estimator == "-":
                ax.plot(r.trajectory.t, metrics.e_fd_n(r.trajectory.e_fd), label="IEEE alone",
                        lw=0.8, color="k")
        ax.set_title(f"{scenario}: E_fd^n, noise+latency")
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("E_fd^n (pu)")
    axes[0].legend()
    fig.tight_layout()
    path = out / "e_fd_n_noisy.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", action="extend", default=None)
    ap.add_argument("--estimators", nargs="+", action="extend", default=None)
    ap.add_argument("--conditions", nargs="+", action="extend", default=None)
    ap.add_argument("--t-end", type=float, default=None, help="override the horizon, s")
    ap.add_argument("--no-averaged", action="store_true",
                    help=f"skip the {AVERAGED} runs (equilibrium averaged over 10 samples)")
    ap.add_argument("--out", type=Path, default=Path("docs") / "estimators")
    ap.add_argument("--ekf-q", type=float, default=None,
                    help="ekf.q_e_q = ekf.q_e_d for every EKF run (default: the settings')")
    args = ap.parse_args(argv)
    # list options repeated add up; absent, every choice
    args.scenarios = list(dict.fromkeys(args.scenarios or SCENARIOS))
    args.estimators = list(dict.fromkeys(args.estimators or ESTIMATORS))
    args.conditions = list(dict.fromkeys(args.conditions or CONDITIONS))
    global EKF_Q
    EKF_Q = args.ekf_q
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for name in ("aec_node", "spm_sim"):
        logging.getLogger(name).setLevel(logging.ERROR)
    args.out.mkdir(parents=True, exist_ok=True)
    runs, rows = [], []
    plan = [(s, "ideal", "-") for s in args.scenarios if "ideal" in args.conditions] + [
        (s, c, e) for s in args.scenarios for c in args.conditions
        for e in [*args.estimators, *(AVERAGED if c != "ideal" and not args.no_averaged
                                      else ())]]
    for i, (name, condition, estimator) in enumerate(plan, 1):
        sc = load_scenario(name)
        if args.t_end:
            sc = sc.with_horizon(args.t_end)
        sc = sc.with_(measurement=CONDITIONS[condition])
        kind = "none" if estimator == "-" else "aec"
        run = simulate(sc, kind, estimator, condition)
        runs.append(run)
        rows.append(summarize(run, sc))
        LOG.info("[%d/%d] %s %s %s: %.1f s wall%s", i, len(plan), name, condition, estimator,
                 run.wall_s, f", DIVERGED {run.diverged}" if run.diverged else "")
    with (args.out / "results.csv").open("w", newline="") as fh:
        keys = sorted({k for r in rows for k in r}, key=lambda k: (k not in rows[0], k))
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")
    table = markdown(rows)
    (args.out / "results.md").write_text(
        "# Estimator study: results\n\nGenerated by `scripts/estimator_study.py` (see "
        "docs/estimators.md for the set-up and the reading).\n\n## Selection\n\n"
        + markdown(selection(rows)) + "\n## Every run\n\n" + table)
    for path in figures(runs, args.out):
        LOG.info("wrote %s", path)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
