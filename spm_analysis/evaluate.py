"""The paper's evaluation in one command, through the ROS system, in both readings.

    spm_aec evaluate [--out docs] [--runs-dir runs/eval] [--t-end S]
                     [--scenarios ...] [--readings a b] [--kinds aec rnc none]
                     [--settings recommended paper] [--reuse] [--no-composed]

The matrix (spm_analysis.matrix): S1, S2, S3 and the stressed S2 × readings (a) controller =
excitation system and (b) u at the AVR summing junction × AEC (recommended setting and the
paper's law as printed) / RNC / IEEE exciters alone (once per scenario: the same plant in both
readings). Recordings RUNS_DIR/<scenario>_<kind>[_<reading>_<setting>].mcap.

Each run is one call of the launcher, one at a time, as a subprocess (spm_runtime.batch):
every run gets fresh processes and its own free ROS_DOMAIN_ID; composed mode (simulator and
controllers as nodes of one process) unless --no-composed. A run that diverges (simulator exit
code 3) is a result (reported as unstable), not a failure. With --reuse a recording is kept
only if it is complete and is the planned run (kind, exciter input, parameters file). The
recordings are then analysed (spm_analysis; indices: docs/metrics.md) and the report is written
to OUT/evaluation.md with its figures (PNG + SVG), summary.json and summary.csv in
OUT/evaluation/.

Exit status: 0 every run gave a result, 1 some run failed (no usable recording; the report
covers the others), 2 bad options or runs that cannot be compared.
"""

from __future__ import annotations

import argparse
import logging
import math
import shlex
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from aec_node.kinds import kind_names
from spm_analysis.eig_section import small_signal_lines
from spm_analysis.evaluation_report import ScenarioSection, write_report
from spm_analysis.figures import (
    CONTROLLER_COLORS,
    PlotRun,
    output_title,
    plot_damping,
    plot_mean_error_comparison,
    plot_output_figure,
)
from spm_analysis.matrix import (
    KINDS,
    READINGS,
    SETTINGS,
    Comparison,
    Evaluation,
    RunRecord,
    comparisons,
    plan,
    plan_records,
    recording_problems,
)
from spm_analysis.mcap_reader import RunFileError
from spm_analysis.metrics import OUTPUTS, IndexSettings
from spm_analysis.paper import BASELINE_SCENARIOS, STRESSED_SCENARIO, baseline_key, scenario_title
from spm_analysis.runs import RunMismatchError, check_same_scenario, read_run
from spm_analysis.summary import analyze_run, write_outputs
from spm_analysis.table_ii import ComparisonCell, compare_scenario
from spm_runtime.batch import LaunchJob, LaunchOptions, run_jobs
from spm_runtime.exit_codes import EXIT_DIVERGED, EXIT_OK, outcome_text
from spm_sim.interface import MachineId
from spm_sim.trajectory import Trajectory

LOG = logging.getLogger("spm_aec.evaluate")

SCENARIOS = (*BASELINE_SCENARIOS.values(), STRESSED_SCENARIO)
FIGURE_DIR = "evaluation"
# Extra per-scenario report sections: callables (Evaluation, scenario name) -> Markdown
# lines, appended to each scenario's section.
SCENARIO_SECTIONS: list[ScenarioSection] = [small_signal_lines]
# The evaluation measures the closed loop, not its timing: a generous per-step deadline keeps
# a loaded host from holding a late command (the scenarios' 2 s was missed on 2 cores at a
# load average of 15-25; the report counts any that still happen).
DEADLINE_S = 30.0
# How the AEC's two settings are drawn (the RNC and IEEE in their kind's colour).
AEC_STYLES = {"recommended": ("tab:red", "-"), "paper": ("darkorange", "--")}
PLUGIN_COLOR = "tab:purple"  # a plug-in kind


# ----------------------------------------------------------------------------- options
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spm_aec evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("docs"),
                   help="report directory: OUT/evaluation.md, OUT/evaluation/* (default: docs)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs/eval"),
                   help="where the MCAP files go (default: runs/eval)")
    p.add_argument("--t-end", type=float, default=None,
                   help="override the scenarios' horizon, s (default: theirs, 10 s)")
    p.add_argument("--scenarios", nargs="+", action="extend", default=None, metavar="SCENARIO",
                   help=f"scenario names or files (default: {' '.join(SCENARIOS)})")
    p.add_argument("--readings", nargs="+", action="extend", default=None, choices=list(READINGS),
                   help="a: controller = excitation system, b: u at the AVR summing "
                        "junction (default: both)")
    p.add_argument("--kinds", nargs="+", action="extend", default=None, choices=kind_names(),
                   help="controller kinds (default: aec rnc none); an installed package's "
                        "kind runs in each reading with the reading's parameters file")
    p.add_argument("--settings", nargs="+", action="extend", default=None, choices=SETTINGS,
                   help="the AEC's settings: recommended (the reading's parameters file), "
                        "paper (config/controllers_paper.yaml) (default: both)")
    p.add_argument("--reuse", action="store_true",
                   help="skip runs whose MCAP file exists, is complete and is the planned run")
    p.add_argument("--composed", action=argparse.BooleanOptionalAction, default=True,
                   help="simulator and controllers in one process (launcher --composed; "
                        "default); --no-composed: one process per controller")
    p.add_argument("--deadline", type=float, default=DEADLINE_S, metavar="S",
                   help="simulator's per-step wall-clock deadline for the commands, s "
                        f"(launcher --deadline; default {DEADLINE_S:g})")
    p.add_argument("--run-timeout", type=float, default=None, metavar="S",
                   help="stop a run that takes longer than S wall-clock seconds")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--no-small-signal", action="store_true",
                   help="skip the eigenvalues of each run's closed loop at the operating point")
    return p


# ----------------------------------------------------------------------------- running
def recording_defects(path: Path) -> list[str]:
    """What makes a recording unusable: lost snapshots, or signs that another run shared the
    ROS domain (its snapshots or commands got recorded).

    One simulator publishes one snapshot per step and a controller answers a repeated step
    from its cache, so a repeated snapshot step or two different commands for one step of one
    machine mean samples from elsewhere; a gap in the snapshot steps means the recorder fell
    behind and lost some (the analysis needs every sample).
    """
    try:
        run = read_run(path, commands=True, allow_incomplete=True)
    except RunFileError as exc:
        return [exc.problem]
    problems = [w for w in run.warnings
                if "repeated snapshot steps" in w or "snapshot steps missing" in w]
    conflicts = 0
    for series in run.commands.values():
        first: dict[int, float] = {}
        for step, u in zip(series.step.tolist(), series.u.tolist(), strict=True):
            conflicts += first.setdefault(step, u) != u
    if conflicts:
        problems.append(f"{conflicts} machine steps with two different recorded commands")
    return problems


def reusable(job: LaunchJob) -> bool:
    """An existing, complete recording of the planned run (else it is run again)."""
    if not job.path.is_file():
        return False
    try:
        run = read_run(job.path, allow_incomplete=True)
    except RunFileError:
        return False
    problems = recording_problems(run, job.config) if isinstance(job, RunRecord) else []
    if problems:
        LOG.info("%s: not reused (%s)", job.path, "; ".join(problems))
    return run.complete and not problems


def execute(records: Sequence[RunRecord], args: argparse.Namespace) -> None:
    """The evaluation's runs, one after the other (spm_runtime.batch)."""
    options = LaunchOptions(t_end=args.t_end, composed=args.composed, deadline=args.deadline,
                            timeout=args.run_timeout, reuse=args.reuse)
    run_jobs(records, options, problems=recording_defects, reusable=reusable)


# ----------------------------------------------------------------------------- analysis
def read_results(records: Sequence[RunRecord], settings: IndexSettings) -> None:
    """Read and summarise every run that left a usable recording of the planned run."""
    for record in records:
        if record.exit_code not in (None, EXIT_OK, EXIT_DIVERGED) and not record.error:
            record.error = outcome_text(record.exit_code)
        if record.error:
            continue
        try:
            run = read_run(record.path, commands=True, allow_incomplete=True)
        except RunFileError as exc:
            record.error = f"no usable recording ({exc.problem})"
            continue
        problems = recording_problems(run, record.config)
        if problems:
            record.error = "not the planned run: " + "; ".join(problems)
            continue
        record.run = run
        record.held, record.max_held_du = held_commands(run)
        record.summary = analyze_run(run, settings)
        record.summary.configuration = record.config.name
        if record.exit_code == EXIT_DIVERGED:
            record.summary.stable = False  # the simulator said so, whatever the file shows


def held_commands(run: Trajectory) -> tuple[int, float]:
    """(count, max |Δu|) of machine steps whose applied u (snapshot) is not the commanded one.

    In lockstep the plant applies each controller's answer to step k; a command that misses
    the simulator's per-step deadline (runtime deadline_s, 2 s) is replaced by the last one
    (missing_command: hold), so the run is no longer the exact closed loop.
    """
    count, worst = 0, 0.0
    step_row = {int(s): k for k, s in enumerate(run.step)}
    for j, series in run.commands.items():
        for step, u in zip(series.step.tolist(), series.u.tolist(), strict=True):
            k = step_row.get(step)
            if k is None or j > run.n_machines:
                continue
            du = abs(float(run.u[k, MachineId(j).position]) - u)
            if du > 0:
                count += 1
                worst = max(worst, du)
    return count, worst


def table_ii_cells(groups: Sequence[Comparison[RunRecord]], settings: IndexSettings
                   ) -> dict[tuple[str, str, str], list[ComparisonCell]]:
    """Table II of every complete comparison of the paper's S1-S3."""
    cells = {}
    for comp in groups:
        key = baseline_key(comp.scenario)
        if key is None:
            continue
        runs = [r.run for r in comp.members.values() if r.run is not None]
        check_same_scenario(runs)
        summaries = [r.summary for r in comp.members.values() if r.summary is not None]
        if len(summaries) > 1:
            cells[comp.key] = compare_scenario(summaries, settings=settings, paper_key=key)
    return cells


def _plot_entry(record: RunRecord) -> PlotRun:
    c = record.config
    color, style = (AEC_STYLES[c.setting] if c.kind == "aec"
                    else (CONTROLLER_COLORS.get(c.kind, PLUGIN_COLOR), "-"))
    label = c.label.removesuffix(f" ({c.reading})") if c.reading else c.label
    return PlotRun(record.run, label, color, style)


def _stem(scenario: str, reading: str, name: str) -> str:
    return f"{scenario}_{reading}_{name}" if reading else f"{scenario}_{name}"


def draw_figures(ev: Evaluation, fig_dir: Path) -> None:
    """Per scenario and reading the paper's four figures and the mean errors; per scenario
    the decay of the COI-relative speeds in both readings."""
    for scenario in ev.scenarios:
        mine = [r for r in ev.records if r.scenario_name == scenario and r.run is not None]
        none = [r for r in mine if r.config.kind == "none"]
        panels = []
        for reading in ev.readings:
            entries = [_plot_entry(r) for r in mine if r.config.reading == reading]
            entries += [_plot_entry(r) for r in none]
            if not entries:
                continue
            panels.append((READINGS[reading].title, entries))
            run = entries[0].run
            figures = ev.figures.setdefault((scenario, reading), {})
            qualifier = READINGS[reading].title
            subtitle = f"{qualifier}: {READINGS[reading].description}"
            for output in OUTPUTS:
                count = run.n_buses if output == "v_t" else run.n_machines
                figures[output] = plot_output_figure(
                    entries, output, fig_dir / f"{_stem(scenario, reading, output)}.png",
                    output_title(scenario, output, count, qualifier), subtitle)
            figures["mean_errors"] = plot_mean_error_comparison(
                entries, fig_dir / f"{_stem(scenario, reading, 'mean_errors')}.png",
                f"{scenario_title(scenario)}: mean errors, {subtitle}")
        if panels:
            ev.figures.setdefault((scenario, ""), {})["damping"] = plot_damping(
                panels, fig_dir / f"{_stem(scenario, '', 'damping')}.png",
                f"{scenario_title(scenario)}: decay of the machines' speeds relative to "
                "their centre of inertia")


def analyze(records: list[RunRecord], out: Path, settings: IndexSettings, figures: bool,
            meta: dict[str, object]) -> Evaluation:
    """Summaries, summary.json/csv, Table II, figures: the Evaluation the report is made of."""
    read_results(records, settings)
    fig_dir = out / FIGURE_DIR
    write_outputs([r.summary for r in records if r.summary is not None], fig_dir, settings)
    analysed = [(r.scenario_name, r.config, r) for r in records if r.summary is not None]
    groups = comparisons(analysed)
    ev = Evaluation(records, groups, table_ii_cells(groups, settings), {}, settings, **meta)
    if figures:
        for stale in [*fig_dir.glob("*.png"), *fig_dir.glob("*.svg")]:
            stale.unlink()  # the directory holds this report's figures only
        draw_figures(ev, fig_dir)
    return ev


def print_table(ev: Evaluation) -> None:
    """Per-run outcome on stdout (CLI output)."""
    for r in ev.records:
        wall = f"{r.wall_s:.0f} s" if r.wall_s is not None else "-"
        wall += " (reused)" if r.reused else ""
        sys.stdout.write(f"{r.name:<40} {r.outcome:<34} {wall}\n")


# ----------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="[evaluate] %(message)s")
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.t_end is not None and not (math.isfinite(args.t_end) and args.t_end > 0):
        LOG.error("--t-end must be > 0, got %s", args.t_end)
        return 2
    # a list option repeated accumulates (action="extend"); absent, it is every choice
    chosen = [list(dict.fromkeys(given or every)) for given, every in (
        (args.scenarios, SCENARIOS), (args.readings, READINGS), (args.kinds, KINDS),
        (args.settings, SETTINGS))]
    records = plan_records(args.runs_dir, plan(*chosen))
    started = datetime.now(UTC).strftime("%Y-%m-%d %H:%M")
    command = shlex.join(["spm_aec", "evaluate", *(argv if argv is not None else sys.argv[1:])])
    t0 = time.monotonic()
    try:
        execute(records, args)
    except KeyboardInterrupt:
        LOG.warning("interrupted: no report written")
        return 130
    runs_wall = time.monotonic() - t0
    LOG.info("all runs done in %.0f s; analysing", runs_wall)
    meta = {"command": command, "composed": args.composed, "t_end": args.t_end,
            "started": started,
            "runs_wall_s": None if all(r.reused for r in records) else runs_wall}
    try:
        ev = analyze(records, args.out, IndexSettings(), not args.no_figures, meta)
    except RunMismatchError as exc:
        LOG.error("runs cannot be compared: %s", exc)
        return 2
    ev.finished = datetime.now(UTC).strftime("%Y-%m-%d %H:%M")
    sections = [] if args.no_small_signal else SCENARIO_SECTIONS
    report = write_report(ev, args.out, sections)
    print_table(ev)
    LOG.info("wrote %s (figures and summary in %s) after %.0f s", report,
             args.out / FIGURE_DIR, time.monotonic() - t0)
    return 0 if all(r.has_result for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
