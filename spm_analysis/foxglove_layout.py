"""The Foxglove layout of a run (config/foxglove/layout.json), made with foxglove-sdk's layout
types (``foxglove.layouts``), so the file is in the format the app imports.

What a user watches of a run (docs/live-view.md), live (`spm_aec run --live`) or from its
recording: the machines' speeds relative to their centre of inertia, their terminal
voltages, field voltages and inputs u, the event log and the simulator's status. The COI
speed and V_t are not fields of /grid/snapshot: a user script in the layout computes them
from each snapshot, with the inertia constants H of the case's machine data as weights (the
weights spm_analysis.run_measures takes), and publishes them on SCRIPT_TOPIC.

    python -m spm_analysis.foxglove_layout [--scenario s2_fault_bus1] > config/foxglove/layout.json
    python -m spm_analysis.foxglove_layout --picture RUN.mcap --out FILE.png

``--picture`` draws what the layout shows of a recorded run with the project's own plotting
(spm_analysis.figures.plot_live_view), for where the app is not at hand.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import foxglove.layouts as fl

from spm_analysis.figures import plot_live_view
from spm_analysis.mcap_reader import RunFileError
from spm_analysis.runs import read_run
from spm_sim import interface
from spm_sim.dynamics import case_machine_data
from spm_sim.interface import MachineId
from spm_sim.scenario import load_scenario

SCRIPT_TOPIC = "/studio_script/spm_view"  # the user script's output topic
DEFAULT_SCENARIO = "s2_fault_bus1"

SCRIPT = """// spm_aec: speeds relative to the centre of inertia and terminal voltages, per machine,
// from each /grid/snapshot (spm_analysis/foxglove_layout.py writes this script).
import { Input } from "./types";

export const inputs = ["%(snapshot)s"];
export const output = "%(output)s";

// inertia constants H of the case's machines, s (the COI weights)
const H: number[] = %(weights)s;

type View = { omega_coi: number[]; v_t: number[] };

export default function script(event: Input<"%(snapshot)s">): View {
  const snap = event.message;
  const omega = Array.from(snap.omega as ArrayLike<number>);
  let sum = 0;
  let weight = 0;
  omega.forEach((w, j) => { sum += H[j] * w; weight += H[j]; });
  const coi = weight > 0 ? sum / weight : 0;
  const buses = Array.from(snap.bus_numbers as ArrayLike<number>);
  const v = Array.from(snap.bus_v as ArrayLike<number>);
  const at = new Map<number, number>();
  buses.forEach((b, i) => at.set(b, i));
  const v_t = Array.from(snap.machine_buses as ArrayLike<number>).map((b) => v[at.get(b) ?? 0]);
  return { omega_coi: omega.map((w) => w - coi), v_t };
}
"""


def _plot(title: str, paths: Sequence[str], y_label: str) -> fl.PlotPanel:
    """A plot of one series per machine, labelled with its MachineId."""
    series = [fl.PlotSeries(value=path, label=f"{int(MachineId.from_position(j))}")
              for j, path in enumerate(paths)]
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=series, show_legend=False, y_axis_label=y_label, x_axis_val="timestamp"))


def layout(weights: Sequence[float]) -> fl.Layout:
    """The layout of a run of len(weights) machines."""
    m = len(weights)
    snapshot = interface.SNAPSHOT
    plots = [
        ("speeds - COI", [f"{SCRIPT_TOPIC}.omega_coi[{j}]" for j in range(m)],
         "omega_j - omega_COI (rad/s)"),
        ("V_t", [f"{SCRIPT_TOPIC}.v_t[{j}]" for j in range(m)], "V_t (pu)"),
        ("E_fd", [f"{snapshot}.e_fd[{j}]" for j in range(m)], "E_fd (pu)"),
        ("u", [f"{snapshot}.u[{j}]" for j in range(m)], "u (pu)"),
    ]
    grid = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(content=_plot(*plots[0])), fl.SplitItem(content=_plot(*plots[1]))])),
        fl.SplitItem(content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(content=_plot(*plots[2])), fl.SplitItem(content=_plot(*plots[3]))])),
    ])
    side = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.TablePanel(title="events",
                                           config=fl.TableConfig(topic_path=interface.EVENTS))),
        fl.SplitItem(content=fl.RawMessagesPanel(title="status", config=fl.RawMessagesConfig(
            topic_path=interface.STATUS, expansion="all"))),
    ])
    source = SCRIPT % {"snapshot": snapshot, "output": SCRIPT_TOPIC,
                       "weights": json.dumps([round(float(h), 6) for h in weights])}
    return fl.Layout(
        content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=3, content=grid), fl.SplitItem(proportion=1, content=side)]),
        user_scripts={"spm_view": fl.UserScript(name="spm_aec view", source_code=source)})


def layout_json(scenario: str = DEFAULT_SCENARIO) -> str:
    """The layout of a scenario's case, as the file holds it (indented, one final newline)."""
    loaded = load_scenario(scenario)
    weights = case_machine_data(loaded.case, loaded.dynamics).H
    return json.dumps(json.loads(layout(weights).to_json()), indent=1) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO,
                        help="a scenario name or file: the layout of its case's machines")
    parser.add_argument("--picture", type=Path, default=None, metavar="RUN",
                        help="draw the layout's panels from this recording instead (--out)")
    parser.add_argument("--out", type=Path, default=Path("live_view.png"),
                        help="the picture's PNG (an SVG is written next to it)")
    args = parser.parse_args(argv)
    if args.picture is None:
        sys.stdout.write(layout_json(args.scenario))
        return 0
    try:
        run = read_run(args.picture)
    except RunFileError as exc:
        parser.error(str(exc))
    print(plot_live_view(run, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
