"""``spm_aec eig SCENARIO --out DIR``: small-signal stability of the grid and the closed loop.

Linearizes the scenario's DAE at its power-flow equilibrium (t = 0, or at --at T after running
the closed loop to T), closes the loop with every machine's controller (its internal states
included, continuous law and sampled-data law at the scenario's dt_control), and writes
  eig.json      {"eigenvalues": [[re, im], ...], "modes": [{"freq_hz", "damping_ratio",
                "top_participants", ...}, ...], "sampled": {...}, "plant": {...}, ...}
  modes.csv, eigenvalues.csv, participation.csv, mode_shapes.csv
  s_plane.png, participation.png, mode_shapes.png
and prints the least-damped modes. Method and sources: docs/small_signal.md.
Exit status: 0 ok, 2 bad input (scenario, options, a point where the model is not smooth).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from aec_node import small_signal as closed
from aec_node.closed_loop import ControllerBank
from aec_node.kinds import assignment, plant_scenario
from spm_analysis import eig_report as report
from spm_sim import small_signal as plant_ss
from spm_sim.dynamics import case_machine_data
from spm_sim.paths import config_dir
from spm_sim.scenario import MACHINE_MODELS, ScenarioError, load_scenario
from spm_sim.simulator import Simulator
from spm_sim.spm_model import EXCITER_INPUTS

log = logging.getLogger("spm_sim.analysis.eig")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spm_aec eig", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario file or name under config/scenarios/")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--controller", default=None, metavar="KINDS",
                   help="every machine's controller kind (aec, rnc, none or an installed "
                        "package's), or per machine DEFAULT,M=KIND,A-B=KIND (default: the "
                        "scenario's); a kind's internal states are linearized like the AEC's")
    # a switch between the models a dynamics file gives (genrou: a dyr's GENROU/GENCLS)
    p.add_argument("--machine-model", choices=MACHINE_MODELS, default=None,
                   help="default: the scenario's (genrou: a dyr scenario's GENROU and GENCLS "
                        "units, with its governors and exciters)")
    p.add_argument("--exciter-input", choices=EXCITER_INPUTS, default=None)
    p.add_argument("--params", type=Path, default=None,
                   help="controllers' ROS parameters file (default: config/controllers.yaml)")
    p.add_argument("--at", type=float, default=0.0, metavar="T",
                   help="linearize at t = T s of the closed-loop run (default 0: the "
                        "power-flow equilibrium)")
    p.add_argument("--method", choices=("auto", "dense", "sparse"), default="auto",
                   help="eigen-solver of the continuous model (sparse: shift-invert, open "
                        "loop only, modes near the electromechanical band)")
    p.add_argument("--discretization", choices=("zoh", "trapezoid"), default="zoh",
                   help="plant over one control period: exact zero-order hold (default) or "
                        "the simulator's own trapezoid steps")
    p.add_argument("--dt-control", type=float, default=None, metavar="S",
                   help="controller sample period (default: the scenario's dt_control; a "
                        "multiple of its step h)")
    p.add_argument("--no-sampled", action="store_true", help="skip the sampled-data loop")
    p.add_argument("--top", type=int, default=10, help="modes to print (default 10)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    return p


def _scenario(args: argparse.Namespace):
    sc = load_scenario(args.scenario)
    changes = {}
    if args.machine_model:
        changes["machine_model"] = args.machine_model
    if args.exciter_input:
        changes["exciter_input"] = args.exciter_input
    if args.dt_control:
        changes["dt_control"] = args.dt_control
        changes["t_end"] = max(1, round(sc.t_end / args.dt_control)) * args.dt_control
    if args.at < 0 or args.at > sc.t_end:
        raise ValueError(f"--at {args.at}: must be within [0, t_end = {sc.t_end}]")
    sc = sc.with_(**changes) if changes else sc
    if args.controller:  # the plant depends on the kinds (exciter_input controller_es)
        try:
            kinds = assignment(args.controller, len(case_machine_data(sc.case, sc.dynamics)))
        except ValueError as exc:
            raise ValueError(f"--controller {args.controller}: {exc}") from exc
        sc = sc.with_controller_kinds(kinds)
    return plant_scenario(sc)


def run(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    sc = _scenario(args)
    params_file = args.params or config_dir() / "controllers.yaml"
    if not Path(params_file).is_file():
        raise ValueError(f"{params_file}: no such parameters file")
    sim = Simulator(sc)
    controllers = closed.build_controllers(sim, params_file)
    if args.at > 0.0:
        bank = ControllerBank(controllers)
        while sim.t < args.at - 1e-9:
            sim.advance(bank(sim.measurements()))
        log.info("ran the closed loop to t = %.3f s", sim.t)
    t_setup = time.perf_counter() - t_start
    plant = plant_ss.linearize(sim, dense={"auto": None, "dense": True,
                                           "sparse": False}[args.method])
    loop = closed.closed_loop(sim, plant, controllers)
    modes = closed.analyze(loop, sampled=not args.no_sampled, method=args.method,
                           discretization=args.discretization)
    open_loop = (modes.continuous if plant.a is None or (
        not len(loop.ctrl.states) and not loop.ctrl.k_meas.any())
        else plant_ss.modal_analysis(plant.a, plant.states, plant.n_machines,
                                     plant.machine_buses))
    buses = plant.machine_buses
    kinds = sorted(set(loop.ctrl.kinds))
    label = (f"{sc.name}: {sc.machine_model}, exciter_input={sc.exciter_input}, "
             f"controller={'/'.join(kinds)}")
    args.out.mkdir(parents=True, exist_ok=True)
    t_total = time.perf_counter() - t_start
    doc = {
        "scenario": sc.name, "scenario_file": str(sc.source), "machine_model": sc.machine_model,
        "exciter_input": sc.exciter_input, "controller": args.controller or "scenario",
        "controller_kinds": loop.ctrl.kinds, "params_file": str(params_file), "at_time": sim.t,
        "n_states": {"plant": plant.n, "controller": len(loop.ctrl.states),
                     "total": plant.n + len(loop.ctrl.states)},
        "operating_point": {
            "t": sim.t, "max_abs_f": plant.max_f,
            "exciter_limits": {"limited_states": plant.limits.n_limited,
                               "at_limit": plant.limits.n_at_limit,
                               "min_margin": report.json_number(plant.limits.min_margin),
                               "closest_state": plant.limits.worst_state}},
        "controller_states": closed.describe_zero_block(loop.ctrl),
        "timing_s": {"setup": t_setup, "linearize_plant": plant.seconds,
                     "linearize_controllers": loop.ctrl.seconds,
                     "closed_loop_matrices": modes.seconds_matrices,
                     "eig_continuous": modes.continuous.seconds,
                     "eig_sampled": modes.sampled.seconds if modes.sampled else None,
                     "total": t_total},
        **report.result_record(modes.continuous, buses),
        "plant": {"modes": [report.mode_record(i + 1, md, buses)
                            for i, md in enumerate(open_loop.modes[:args.top * 3])],
                  "note": "open loop (u = 0): the least-damped modes"},
    }
    results = {"continuous": modes.continuous}
    if modes.sampled is not None:
        doc["sampled"] = report.result_record(modes.sampled, buses)
        results["sampled"] = modes.sampled
    out_paths = [report.write_json(args.out / "eig.json", doc)]
    out_paths += report.write_csvs(args.out, results, buses)
    if not args.no_figures:
        out_paths.append(report.plot_s_plane(args.out / "s_plane.png", modes.continuous,
                                             modes.sampled, label))
        out_paths.append(report.plot_participation(args.out / "participation.png",
                                                   modes.continuous, buses, label))
        out_paths.append(report.plot_mode_shapes(args.out / "mode_shapes.png",
                                                 modes.continuous, label))
    print(label)
    print(f"{plant.n} plant states + {len(loop.ctrl.states)} controller states "
          f"({doc['controller_states']}); operating point t = {sim.t:g} s, max |f| = "
          f"{plant.max_f:.1e}; exciter and governor limits: {plant.limits.n_at_limit} of "
          f"{plant.limits.n_limited} limited states at a limit")
    unstable = [md for md in modes.continuous.modes if md.damping_ratio < 0]
    if unstable:
        print(f"UNSTABLE: {len(unstable)} mode(s) with positive real part:")
        for md in unstable[:10]:
            states = ", ".join(f"{t['state']} {t['participation']:.2f}"
                               for t in md.top_states[:3])
            lam = md.eigenvalue
            print(f"  λ = {lam.real:.4f} {lam.imag:+.4f}j ({md.kind}; {states})")
    if modes.sampled is not None:
        outside = [md for md in modes.sampled.modes if md.damping_ratio < 0]
        if outside:
            worst = max(abs(md.z) for md in outside)
            print(f"UNSTABLE sampled loop (dt = {sc.dt_control * 1e3:g} ms): {len(outside)} "
                  f"mode(s) outside the unit circle, max |z| = {worst:.4f}")
    print(f"least-damped modes (continuous law; sampled at dt = {sc.dt_control * 1e3:g} ms):")
    print(report.format_modes(modes.continuous, modes.sampled, args.top))
    print(f"time: {t_total:.1f} s (linearize {plant.seconds + loop.ctrl.seconds:.2f} s, "
          f"eig {modes.continuous.seconds:.2f} s"
          + (f" + sampled {modes.sampled.seconds:.2f} s" if modes.sampled else "") + ")")
    print("wrote " + ", ".join(str(p) for p in out_paths))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    if args.top < 1:
        build_parser().error("--top must be >= 1")
    try:
        return run(args)
    except (ScenarioError, ValueError, NotImplementedError) as exc:
        log.error("%s", exc)
        return 2


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    sys.exit(main())
