#!/usr/bin/env python3
"""Eigenvalues of the closed loop next to what the nonlinear runs show, per controller kind.

    nice -n 10 .venv/bin/python scripts/eig_vs_ringdown.py [SCENARIO] [--kinds aec rnc none]
        [--params config/controllers.yaml] [--drift-seconds 60] [--exciter-input X]

For each kind (every machine the same kind, the scenario's layout otherwise):
- small-signal: the closed loop at the power-flow equilibrium (aec_node.small_signal), the
  least-damped electromechanical mode, the slowest-decaying one (largest Re λ) and the
  largest real part of any non-zero eigenvalue, continuous law and sampled at dt_control;
- ring-down: the scenario run offline (aec_node.offline, the same loop the ROS graph runs),
  the speeds relative to the inertia-weighted centre, their RMS over machines in 1 s windows,
  σ = slope of ln RMS over the last 8 s (more negative = better damped), and the dominant
  frequency of the most-swinging machine's relative speed (Hann-windowed FFT, same 8 s);
- small perturbation (--drift-seconds T > 0): machine 5's speed moved by 1e-3 rad/s at t = 0
  (no fault), run for T s; the growth or decay rate of max |Δ(δ - δ_COI)| fitted over the
  second half of the run, from the nonlinear simulator and from the linear closed-loop model
  stepped the same way (the slowest modes the perturbation excites dominate there).
"""

from __future__ import annotations

import argparse
import itertools
import logging
import sys
from pathlib import Path

import numpy as np

from aec_node import small_signal as closed
from aec_node.closed_loop import ControllerBank, run_closed_loop
from spm_sim import small_signal as ss
from spm_sim.dynamics import case_machine_data
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator

WINDOW_S = 1.0
FIT_S = 8.0


def eigen_summary(sc, params: Path, kind: str) -> dict:
    sim = Simulator(sc.with_(controllers={"default": kind}))
    plant = ss.linearize(sim)
    loop = closed.closed_loop(sim, plant, closed.build_controllers(sim, params))
    res = closed.analyze(loop)
    out = {}
    for name, r in (("cont", res.continuous), ("samp", res.sampled)):
        em = r.oscillatory(electromechanical_only=True)
        slowest = max(em, key=lambda md: md.eigenvalue.real)
        nonzero = [md for md in r.modes if md.kind != "zero"]
        out[name] = {"least": em[0], "slowest": slowest,
                     "max_re": max(md.eigenvalue.real for md in nonzero),
                     "n_unstable": sum(md.eigenvalue.real > 0 for md in nonzero)}
    return out


def coi_relative(delta_or_omega: np.ndarray, h: np.ndarray) -> np.ndarray:
    return delta_or_omega - (delta_or_omega @ h / h.sum())[:, None]


def ringdown(sc, params: Path, kind: str) -> tuple[float, float]:
    res = run_closed_loop(sc.with_(controllers={"default": kind}), params)
    t = np.asarray(res.t)
    h = case_machine_data(sc.case, sc.dynamics).H
    w = coi_relative(np.asarray(res.omega), h)
    t0 = t[-1] - FIT_S
    edges = np.arange(t0, t[-1] + 1e-9, WINDOW_S)
    mids, rms = [], []
    for a, b in itertools.pairwise(edges):
        sel = (t >= a) & (t < b)
        mids.append(0.5 * (a + b))
        rms.append(np.sqrt(np.mean(w[sel] ** 2)))
    sigma = float(np.polyfit(mids, np.log(rms), 1)[0])
    sel = t >= t0
    j = int(np.argmax(np.sqrt(np.mean(w[sel] ** 2, axis=0))))
    sig = w[sel, j] * np.hanning(int(sel.sum()))
    n_fft = 16 * len(sig)
    spec = np.abs(np.fft.rfft(sig, n_fft))
    freqs = np.fft.rfftfreq(n_fft, d=float(t[1] - t[0]))
    return sigma, float(freqs[int(np.argmax(spec[1:])) + 1])


def drift_rate(sc, params: Path, kind: str, seconds: float) -> tuple[float, float]:
    """(nonlinear, linear) decay/growth rate of max |Δ(δ - δ_COI)| over the second half of a
    run after machine 5's speed is moved by 1e-3 rad/s; the linear one from the closed-loop
    model stepped like the simulator (trapezoid, u held), the same statistic."""
    run = sc.with_(events=[], t_end=seconds, solver={"tol": 1e-11},
                   controllers={"default": kind})
    sim = Simulator(run)
    ctrls = closed.build_controllers(sim, params)
    plant = ss.linearize(sim)
    step = closed.closed_loop(sim, plant, ctrls).sampled("trapezoid", run.substeps)
    bank = ControllerBank(ctrls)
    h = sim.machines.H
    m = sim.m
    x0 = sim.x.copy()
    x = sim.x.copy()
    x[m + 4] += 1e-3
    sim.x, sim.y = x, sim.solver.solve_algebraic(x, sim.y)
    z = np.zeros(len(step))
    z[:plant.n] = (x - x0)[plant.keep]
    ts, dev, dev_lin = [], [], []
    while not sim.done:
        sim.advance(bank(sim.measurements()))
        z = step @ z
        ts.append(sim.t)
        dev.append(np.max(np.abs(coi_relative((sim.x - x0)[None, :m], h)[0])))
        dev_lin.append(np.max(np.abs(coi_relative(z[None, :m], h)[0])))  # δ come first
    ts = np.array(ts)
    sel = ts >= seconds / 2
    return tuple(float(np.polyfit(ts[sel], np.log(np.array(d)[sel]), 1)[0])
                 for d in (dev, dev_lin))


def main() -> int:
    logging.basicConfig(level=logging.WARNING)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", nargs="?", default="s2_fault_bus1")
    p.add_argument("--kinds", nargs="+", action="extend", default=None,
                   help="controller kinds; repeated, they add up (default: aec rnc none)")
    p.add_argument("--params", type=Path, default=config_dir() / "controllers.yaml")
    p.add_argument("--drift-seconds", type=float, default=60.0)
    p.add_argument("--exciter-input", default=None, help="replace the scenario's")
    args = p.parse_args()
    args.kinds = list(dict.fromkeys(args.kinds or ["aec", "rnc", "none"]))
    sc = load_scenario(args.scenario)
    if args.exciter_input:
        sc = sc.with_(exciter_input=args.exciter_input)
    print(f"{sc.name}: {sc.machine_model}, exciter_input={sc.exciter_input}, dt_control = "
          f"{sc.dt_control * 1e3:g} ms, params {args.params}")
    print("| controller | least-damped EM mode: f (Hz), ζ [sampled] | slowest EM decay: "
          "Re λ (1/s), f (Hz) | max Re λ, non-zero (1/s) [unstable] | ring-down σ (1/s), "
          "f (Hz) | perturbation: simulator [linear model] rate (1/s) |")
    print("|---|---|---|---|---|---|")
    for kind in args.kinds:
        e = eigen_summary(sc, args.params, kind)
        c, s = e["cont"], e["samp"]
        sigma, f_dom = ringdown(sc, args.params, kind)
        rate, rate_lin = drift_rate(sc, args.params, kind, args.drift_seconds) if (
            args.drift_seconds > 0) else (float("nan"), float("nan"))
        least, ls = c["least"], s["least"]
        print(f"| {kind} | {least.freq_hz:.3f}, {least.damping_ratio:.4f} "
              f"[{ls.freq_hz:.3f}, {ls.damping_ratio:.4f}] | "
              f"{c['slowest'].eigenvalue.real:.3f}, {c['slowest'].freq_hz:.3f} | "
              f"{c['max_re']:+.4f} [{c['n_unstable']}] | {sigma:.3f}, {f_dom:.3f} | "
              f"{rate:+.4f} [{rate_lin:+.4f}] |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
