"""Dynamic contingency screening: every contingency of a set × every controller kind.

    spm_aec screen SCENARIO --set n-1 --controllers none,aec,rnc --out DIR
                   [--params FILE] [--workers N | --scheduler tcp://HOST:PORT]
                   [--only ID ...] [--limit N] [--t-clear S] [--no-cct] [--report-only] [--prune]

SCENARIO gives the grid, its data, the plant's options and the step (its own events are
replaced by each contingency's). --set is a generated set (bus-faults, n-1, load-steps,
gen-trip: spm_sim.contingencies) or a contingency YAML file. For each contingency and
controller kind (spm_analysis.screen_task): stability at a fixed clearing time, the critical
clearing time by bisection, post-fault damping, angle excursion, voltage recovery, field
effort. The tasks run
on Dask (spm_analysis.screen_engine: a LocalCluster of one worker per core by default); the
results go to DIR/results/ (Parquet) as they finish, and a rerun with the same options
computes only what is missing. Then DIR/report.md with its figures in DIR/figures/
(spm_analysis.screen_report) and DIR/screen.json (the screen's definition and engine figures).

Exit status: 0 every task gave a result, 1 some task failed (the report lists them), 2 bad
options or input (nothing was run).
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import yaml

from aec_node.kinds import assignment, kind_names
from aec_node.settings import read_parameters_file, settings_for_node
from spm_analysis.screen_engine import EngineError, EngineReport, run_tasks
from spm_analysis.screen_report import write_report
from spm_analysis.screen_store import ResultStore, StoreError
from spm_analysis.screen_task import ScreenOptions, ScreenTask
from spm_sim.contingencies import (
    GENERATED_SETS,
    SPLIT_SEED,
    ContingencyError,
    ContingencySet,
    contingency_set,
)
from spm_sim.interface import MachineId
from spm_sim.paths import config_dir
from spm_sim.scenario import ScenarioError, load_scenario
from spm_sim.simulator import Simulator
from spm_sim.spm_model import EXCITER_INPUTS

LOG = logging.getLogger("spm_aec.screen")
DEFAULTS = ScreenOptions()


def _kinds(text: str) -> list[str]:
    """Kinds, comma-separated; a text with '=' is one per-machine assignment (a mixed grid,
    aec_node.kinds.assignment), checked against the grid in plan_tasks."""
    if "=" in text:
        return [text.strip()]
    kinds = [k for k in text.replace(",", " ").split() if k]
    bad = [k for k in kinds if k not in kind_names()]
    if bad or not kinds:
        raise argparse.ArgumentTypeError(f"controller kinds are {', '.join(kind_names())}"
                                         f" (the installed ones, comma-separated), got "
                                         f"{text!r}")
    return kinds


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spm_aec screen", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario name (config/scenarios) or file: the base case")
    p.add_argument("--set", required=True, dest="contingency_set", metavar="SET",
                   help=f"{' | '.join(GENERATED_SETS)} | a contingency YAML file")
    p.add_argument("--controllers", type=_kinds, action="extend", metavar="KINDS",
                   help="controller kinds, comma-separated, repeatable (default: none,aec,rnc;"
                        " any installed kind: aec_node.kinds); an argument with '=' is one "
                        "per-machine assignment, e.g. aec,7=rnc (a mixed grid)")
    p.add_argument("--out", type=Path, required=True, help="results and report directory")
    p.add_argument("--params", type=Path, default=None,
                   help="controllers' ROS parameters file (default: config/controllers.yaml)")
    engine = p.add_mutually_exclusive_group()
    engine.add_argument("--workers", type=int, default=None, metavar="N",
                        help="LocalCluster worker processes (default: one per core); "
                             "0: serially in this process, no Dask")
    engine.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="an existing Dask cluster's scheduler (tcp://HOST:PORT)")
    p.add_argument("--only", nargs="+", action="extend", metavar="ID",
                   help="only these contingency ids (repeatable)")
    p.add_argument("--limit", type=int, default=None, metavar="N",
                   help="only the first N contingencies of the set")
    p.add_argument("--split", choices=("train", "test"), default=None,
                   help="only the training or the test half of the set (a split fixed by "
                        "--split-seed: tune on one, judge on the other)")
    p.add_argument("--split-seed", type=int, default=SPLIT_SEED, metavar="N",
                   help=f"the split's seed (default {SPLIT_SEED})")
    p.add_argument("--t-start", type=float, default=DEFAULTS.t_start, metavar="S",
                   help=f"disturbance time, s (default {DEFAULTS.t_start:g})")
    p.add_argument("--t-clear", type=float, default=DEFAULTS.t_clear, metavar="S",
                   help="fixed clearing time of the damping run, s after the start "
                        f"(default {DEFAULTS.t_clear:g})")
    p.add_argument("--t-end", type=float, default=DEFAULTS.t_end, metavar="S",
                   help=f"end of the fixed-clearing run, s (default {DEFAULTS.t_end:g})")
    p.add_argument("--no-cct", action="store_true", help="no critical clearing times")
    p.add_argument("--cct-t-end", type=float, default=DEFAULTS.cct_t_end, metavar="S",
                   help="a CCT run is stable if synchronism holds to this time, s "
                        f"(default {DEFAULTS.cct_t_end:g})")
    p.add_argument("--cct-bracket", type=float, nargs=2, default=DEFAULTS.cct_bracket,
                   metavar=("LO", "HI"), help="clearing times searched, s (default "
                   f"{DEFAULTS.cct_bracket[0]:g} {DEFAULTS.cct_bracket[1]:g})")
    p.add_argument("--cct-tol", type=float, default=DEFAULTS.cct_tol, metavar="S",
                   help=f"bisection tolerance, s (default {DEFAULTS.cct_tol:g})")
    p.add_argument("--load-scale", type=float, default=None, metavar="X",
                   help="the scenario at another loading: every load and dispatch times X, "
                        "the power flow solved again (scenario key load_scale)")
    p.add_argument("--exciter-input", default=None, choices=EXCITER_INPUTS,
                   help="the scenario with another exciter_input, e.g. avr_summing (u at the "
                        "IEEE exciter's summing junction: the evaluation's reading (b), with "
                        "--params config/controllers_avr_summing.yaml)")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: the report from the results stored in OUT")
    p.add_argument("--prune", action="store_true",
                   help="afterwards drop the stored results this screen's tasks do not use "
                        "(older code, parameters or options; with --only or --limit, every "
                        "other contingency's), so OUT holds one row per contingency and kind")
    p.add_argument("--write-scenarios", action="store_true",
                   help="also write each contingency's fixed-clearing run as a scenario file, "
                        "OUT/scenarios/<id>.yaml, for `spm_aec run` (through ROS)")
    return p


def scenario_file_name(contingency_id: str) -> str:
    return contingency_id.replace(":", "_") + ".yaml"


def write_scenarios(out: Path, tasks: Sequence[ScreenTask]) -> Path:
    """Each contingency's fixed-clearing run as a scenario file (its base's controllers)."""
    directory = out / "scenarios"
    directory.mkdir(parents=True, exist_ok=True)
    for task in {t.contingency.id: t for t in tasks}.values():
        opt, c = task.options, task.contingency
        sc = c.scenario(task.base, opt.t_start, opt.t_clear if c.is_fault else None,
                        opt.t_end)
        doc = {**sc.to_document(), "description": c.description or c.id}
        text = (f"# Contingency {c.id} of a screen of {task.base.name}; through ROS: "
                f"spm_aec run {directory / scenario_file_name(c.id)} --controller KIND\n")
        (directory / scenario_file_name(c.id)).write_text(
            text + yaml.safe_dump(doc, sort_keys=False))
    return directory


def options_from(args: argparse.Namespace) -> ScreenOptions:
    return ScreenOptions(t_start=args.t_start, t_clear=args.t_clear, t_end=args.t_end,
                         cct=not args.no_cct, cct_t_end=args.cct_t_end,
                         cct_bracket=tuple(args.cct_bracket), cct_tol=args.cct_tol)


def plan_tasks(args: argparse.Namespace) -> tuple[list[ScreenTask], ContingencySet, Path]:
    """Every input checked before anything runs (ValueError naming what is wrong)."""
    options = options_from(args)
    base = load_scenario(args.scenario)
    if args.load_scale is not None:
        base = base.with_(load_scale=args.load_scale)
    if args.exciter_input is not None:
        base = base.with_(exciter_input=args.exciter_input)
    Simulator(base)  # the base case must initialize (power flow, machines)
    contingencies = contingency_set(args.contingency_set, base)
    if args.split:
        contingencies = contingencies.split(args.split, args.split_seed)
    if args.only:
        contingencies = contingencies.select(args.only)
    if args.limit is not None:
        if args.limit < 1:
            raise ValueError(f"--limit must be >= 1, got {args.limit}")
        contingencies = ContingencySet(contingencies.name,
                                       contingencies.contingencies[:args.limit],
                                       contingencies.skipped)
    params_file = args.params or config_dir() / "controllers.yaml"
    try:
        parameters = read_parameters_file(params_file)
        for machine in MachineId.all(Simulator(base).n_machines):
            settings_for_node(parameters, machine.controller_node)
    except OSError as exc:
        raise ValueError(f"--params {params_file}: cannot read ({exc.strerror})") from exc
    except Exception as exc:  # yaml errors, unknown keys, bad values: input errors
        raise ValueError(f"--params {params_file}: {exc}") from exc
    kinds = list(dict.fromkeys(args.controllers or ["none", "aec", "rnc"]))
    n_machines = Simulator(base).n_machines
    for kind in kinds:
        try:
            assignment(kind, n_machines)
        except ValueError as exc:
            raise ValueError(f"--controllers {kind}: {exc}") from exc
    tasks = [ScreenTask(base, c, kind, parameters, options)
             for c in contingencies.contingencies for kind in kinds]
    return tasks, contingencies, Path(params_file)


def _last_run(path: Path, command: str, engine: dict) -> tuple[str, dict]:
    """The command and engine figures of the screen that last ran into this directory (its
    screen.json), else the given ones."""
    try:
        last = json.loads(path.read_text())
        return last["command"], last["engine"]
    except (OSError, ValueError, KeyError):
        return command, engine


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.getLogger("distributed").setLevel(logging.WARNING)  # its INFO: every worker's life
    try:
        tasks, contingencies, params_file = plan_tasks(args)
        store = ResultStore(args.out / "results")
    except (ValueError, ScenarioError, ContingencyError, StoreError) as exc:
        print(f"spm_aec screen: {exc}", file=sys.stderr)
        return 2
    kinds = list(dict.fromkeys(t.controller for t in tasks))
    LOG.info("screen: %s × %s on %s: %d tasks (%d contingencies not screened)",
             contingencies.name, ",".join(kinds), args.scenario, len(tasks),
             len(contingencies.skipped))
    if args.write_scenarios:
        LOG.info("scenario files: %s", write_scenarios(args.out, tasks))
    engine = EngineReport(engine="none (report only)")
    if not args.report_only:
        try:
            engine = run_tasks(tasks, store, workers=args.workers, scheduler=args.scheduler)
        except EngineError as exc:
            print(f"spm_aec screen: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            LOG.warning("interrupted: the results so far are in %s; rerun to go on",
                        store.directory)
            return 130
    keys = {t.key for t in tasks}
    if args.prune:
        LOG.info("pruned %d stored results this screen does not use", store.keep_only(keys))
    rows = [r for r in store.read_rows() if r["key"] in keys]
    command = "spm_aec screen " + shlex.join(sys.argv[2:] if argv is None else argv)
    engine_figures = asdict(engine)
    if args.report_only:  # the report of the run that computed the results, written anew
        command, engine_figures = _last_run(args.out / "screen.json", command, engine_figures)
    definition = {
        "command": command,
        "scenario": args.scenario, "set": contingencies.name, "controllers": kinds,
        "params_file": str(params_file), "options": options_from(args).to_dict(),
        "contingencies": len(contingencies), "skipped": contingencies.skipped,
        "engine": engine_figures,
    }
    (args.out / "screen.json").write_text(json.dumps(definition, indent=1) + "\n")
    report = write_report(args.out, rows, definition, tasks)
    missing = len(keys) - sum(1 for r in rows if not r["error"])
    LOG.info("report: %s (%d results, %d missing or failed)", report, len(rows), missing)
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
