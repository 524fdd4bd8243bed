"""Run by test_controller_kinds.py under an interpreter that has the example package (and
the test's faulty kinds) installed: prints one JSON line of what it found.

    python kinds_probe.py discover
    python kinds_probe.py matrix
    python kinds_probe.py compare RUN.mcap KINDS EXCITER_INPUT T_END
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from aec_node import kinds
from aec_node.closed_loop import ControllerBank
from aec_node.controllers import make_controller
from aec_node.settings import settings_from_dict
from spm_analysis.matrix import comparisons, plan
from spm_analysis.runs import read_run
from spm_sim.controller_kinds import kind_names
from spm_sim.interface import STATUS_HELD, STATUS_OK, MachineId
from spm_sim.paths import config_dir
from spm_sim.scenario import ScenarioError, load_scenario
from spm_sim.simulator import run

PARAMS = config_dir() / "controllers.yaml"


def error_of(call) -> str:
    try:
        call()
    except (ValueError, ScenarioError) as exc:
        return f"{type(exc).__name__}: {exc}"
    return ""


def discover() -> dict:
    pss = kinds.controller_class("pss")
    return {
        "names": list(kind_names()),
        "pss": f"{pss.__module__}:{pss.__name__}",
        "pss_replaces_exciter": kinds.replaces_exciter("pss"),
        "unknown": error_of(lambda: make_controller("pid", {}, {}, 0.01)),
        "scenario_unknown": error_of(lambda: load_scenario("s2_fault_bus1").with_(
            controllers={"default": "pid"})),
        "broken": error_of(lambda: make_controller("broken", {}, {}, 0.01)),
        "section_unknown_key": error_of(lambda: settings_from_dict(
            {"kind": "pss", "pss": {"k": 5.0, "bogus": 1.0}})),
        "section_bad_value": error_of(lambda: settings_from_dict({"pss.t_w": -1.0})),
        "section": repr(settings_from_dict({"kind": "pss", "pss.k": 5.0}).section()),
        "pss_source": [p.name for p in kinds.source_files("pss")],
    }


def matrix() -> dict:
    """The evaluation's plan and comparisons with the example kind among them."""
    from_plan = plan(["s2_fault_bus1"], kinds=["aec", "pss", "none"], settings=["recommended"])
    groups = comparisons([(sc, c, c.name) for sc, c in from_plan])
    return {"plan": [c.name for _, c in from_plan], "labels": [c.label for _, c in from_plan],
            "comparisons": [{"key": list(g.key), "members": g.members} for g in groups]}


def statuses(path: str) -> dict[int, list[tuple[int, int, int, str]]]:
    """machine -> [(last_step, rejected_inputs, len(estimates), kind)] of its recorded
    ControllerStatus messages."""
    out: dict[int, list[tuple[int, int, int, str]]] = {}
    with AnyReader([Path(path)]) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/controller_status")]
        for c, _, raw in reader.messages(conns):
            msg = reader.deserialize(raw, c.msgtype)
            out.setdefault(int(msg.machine_index), []).append(
                (int(msg.last_step), int(msg.rejected_inputs), len(msg.estimates),
                 str(msg.controller_kind)))
    return out


def compare(path: str, spec: str, exciter_input: str, t_end: float) -> dict:
    sc = load_scenario("s2_fault_bus1").with_horizon(t_end).with_(exciter_input=exciter_input)
    machine_kinds = kinds.assignment(spec, 54)
    sc = kinds.plant_scenario(sc.with_controller_kinds(machine_kinds))
    bank = ControllerBank.build(sc, PARAMS, record=True)
    reference = run(sc, bank, bank.label)
    recorded = read_run(path, commands=True)
    diffs = {name: float(np.abs(getattr(recorded, name) - getattr(reference, name)).max())
             for name in ("omega", "bus_v", "e_fd", "u", "q_e")}
    faulty = {}
    status_msgs = statuses(path)
    for j, kind in enumerate(machine_kinds):
        if kind not in ("raises", "nan", "nothing"):
            continue
        machine = int(MachineId.from_position(j))
        offline = [int(s) for s in bank.statuses[j]]
        series = recorded.commands[machine]
        cumulative = np.cumsum([s != STATUS_OK for s in offline])
        faulty[kind] = {
            "offline_held_steps": [k for k, s in enumerate(offline) if s == STATUS_HELD],
            "recorded_held_steps": [int(k) for k, s in zip(series.step, series.status,
                                                            strict=True) if s == STATUS_HELD],
            "offline_rejected": int(bank.controllers[j].rejected_inputs),
            "status_rejected_match": all(int(cumulative[step]) == rejected
                                         for step, rejected, _, _ in status_msgs[machine]),
            "status_messages": len(status_msgs[machine]),
            "held_equals_previous": bool(all(
                reference.u[k, j] == reference.u[k - 1, j]
                for k, s in enumerate(offline) if s == STATUS_HELD and k > 0)),
        }
    kinds_recorded = sorted({c.controller_kind for c in recorded.commands.values()})
    status_of = {kind: sorted({(n, k) for msgs in status_msgs.values()
                               for _, _, n, k in msgs if k == kind})
                 for kind in set(machine_kinds)}
    return {"diffs": diffs, "max_u": float(np.abs(reference.u).max()), "faulty": faulty,
            "label": recorded.controller_kind, "kinds_recorded": kinds_recorded,
            "status_estimates": {k: [n for n, _ in v] for k, v in status_of.items()},
            "completed": reference.diverged is None and len(recorded.t) == len(reference.t)}


def main(argv: list[str]) -> int:
    if argv[0] == "discover":
        result = discover()
    elif argv[0] == "matrix":
        result = matrix()
    elif argv[0] == "compare":
        result = compare(argv[1], argv[2], argv[3], float(argv[4]))
    else:
        raise SystemExit(f"unknown command {argv[0]!r}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
