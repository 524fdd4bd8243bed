"""Communication filters (spm_runtime.links): their configuration, their seeded draws, their
timing, and runs through them (the lockstep exact under loss and delay, a seeded filter the
same run twice, realtime commands late by the filter's delay)."""

from __future__ import annotations

import csv
import io
import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from aec_node.closed_loop import run_closed_loop
from spm_analysis.runs import read_run
from spm_runtime.dds import free_domain_id
from spm_runtime.launcher import build_parser, make_plan
from spm_runtime.links import (
    CONFIG_ATTACHMENT,
    TRACE_ATTACHMENT,
    LinkConfigError,
    Links,
    parse_links,
    run_links,
)
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario

M = 54
LOSSY = {"seed": 5,
         "measurement": {"delay": 0.002, "random_delay": {"distribution": "uniform",
                                                           "min": 0.0, "max": 0.003},
                         "random_drop": 0.1},
         "command": {"random_delay": {"distribution": "exponential", "mean": 0.001},
                     "random_drop": 0.1}}


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def fates(links: Links) -> dict[tuple[str, ...], bool]:
    """(direction, machine, step, attempt) -> dropped?, from the trace as recorded"""
    rows = csv.DictReader(io.StringIO(links.trace_csv().decode()))
    return {(r["direction"], r["machine"], r["step"], r["attempt"]): r["delivered_ns"] == "-1"
            for r in rows}


# --- configuration -------------------------------------------------------------------------
@pytest.mark.parametrize(("doc", "needle"), [
    ({"measurment": {}}, "'links.measurment': unknown key"),
    ({"command": {"random_drop": 1.0}}, "'links.command.random_drop': expected a number in "
                                        "[0, 1)"),
    ({"command": {"delay": -0.1}}, "'links.command.delay'"),
    ({"measurement": {"random_delay": {"distribution": "pareto"}}}, "distribution one of"),
    ({"measurement": {"random_delay": {"distribution": "uniform", "min": 0.1, "max": 0.0}}},
     "max must be >= min"),
    ({"measurement": {"random_delay": {"distribution": "normal", "mean": 0.01}}},
     "'links.measurement.random_delay.stdev': missing"),
    ({"machines": {55: {"command": {"delay": 0.1}}}}, "'links.machines.55': expected a machine "
                                                      "index 1..54"),
    ({"machines": {3: {"commands": {}}}}, "'links.machines.3'"),
    ({"seed": -1}, "'links.seed'"),
    ([1, 2], "'links': expected a mapping"),
])
def test_a_bad_links_section_names_the_key(doc, needle):
    with pytest.raises(LinkConfigError, match=None) as err:
        parse_links(doc, M)
    assert needle in str(err.value)


def test_a_machine_overrides_only_what_it_names():
    config = parse_links({"measurement": {"delay": 0.01, "random_drop": 0.2},
                          "machines": {"machine_07": {"measurement": {"random_drop": 0.5}}}}, M)
    seventh, other = config.filters["measurement"][6], config.filters["measurement"][0]
    assert (seventh.delay, seventh.random_drop) == (0.01, 0.5)
    assert (other.delay, other.random_drop) == (0.01, 0.2)
    assert not config.filters["command"][6].active
    assert not parse_links(None, M).active


def test_a_bad_scenario_links_section_stops_the_launcher_before_anything_starts(tmp_path):
    scenario = yaml.safe_load((config_dir() / "scenarios" / "s2_fault_bus1.yaml").read_text())
    scenario["runtime"] = {"links": {"command": {"random_drop": 2}}}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(scenario))
    with pytest.raises(ValueError, match=r"bad.yaml: 'runtime.links.command.random_drop'"):
        make_plan(build_parser().parse_args([str(path), "--no-record"]))


# --- draws and timing ----------------------------------------------------------------------
def feed(links: Links, order: list[int], steps: int, attempts: int) -> None:
    for step in range(steps):
        for _ in range(attempts):
            for j in order:
                for direction in ("measurement", "command"):
                    links.pass_message(direction, j, step, lambda: None)


def test_the_fate_of_a_message_is_a_function_of_seed_machine_step_and_attempt():
    """Counter-based draws: another order of the same messages gives each the same fate
    (the simulator's scheduling cannot change which messages are lost)."""
    config = parse_links(LOSSY, M)
    a, b = Links(config, FakeClock()), Links(config, FakeClock())
    feed(a, list(range(M)), steps=20, attempts=6)  # 6 > the draws made in one call
    feed(b, list(reversed(range(M))), steps=20, attempts=6)
    assert fates(a) == fates(b)
    c = Links(parse_links({**LOSSY, "seed": 6}, M), FakeClock())
    feed(c, list(range(M)), steps=20, attempts=6)
    assert fates(c) != fates(a)
    lost = np.mean(list(fates(a).values()))
    assert 0.08 < lost < 0.12  # 12960 messages, p = 0.1


def test_held_messages_are_delivered_when_due_and_not_before():
    clock = FakeClock()
    links = Links(parse_links({"measurement": {"delay": 0.02}}, M), clock)
    got: list[int] = []
    for j in range(3):
        links.pass_message("measurement", j, 0, lambda j=j: got.append(j))
    links.pass_message("command", 0, 0, lambda: got.append(-1))  # no command filter: at once
    assert got == [-1] and links.next_due() == pytest.approx(100.02)
    assert links.wait_bound(0.05) == pytest.approx(0.02)
    clock.now += 0.019
    assert links.release() == 0 and got == [-1]
    clock.now += 0.002
    assert links.release() == 3 and got == [-1, 0, 1, 2]
    assert links.next_due() == float("inf")


def test_in_realtime_a_reordered_late_answer_never_replaces_a_newer_steps_command():
    """The link filters' random delay (uniform over 0-3 periods) reorders machine 1's answers:
    a later step's often arrives before an earlier one's. Through the simulator's gate and
    board, the input applied at each step is never an older step's than the one before it,
    and the reordering did happen (older answers came after newer ones and were not taken)."""
    from spm_runtime.auth import RunKeys
    from spm_runtime.lockstep import CommandBoard, CommandGate

    period = 0.01
    clock = FakeClock()
    links = Links(parse_links({"seed": 3, "command": {"random_delay": {
        "distribution": "uniform", "min": 0.0, "max": 3 * period}}}, M), clock)
    keys = RunKeys.fresh()
    signer = keys.signer(1)
    gate = CommandGate(keys, np.full(M, np.inf))
    board = CommandBoard(M, "hold", 5)
    arrived: list[int] = []  # the steps of machine 1's answers, in the order they came
    applied_steps: list[int] = []
    current = [0]  # the simulator's step when a held answer comes in

    def deliver(step: int) -> None:  # u = the step answered: the input applied says which
        arrived.append(step)
        u = float(step)
        board.take(0, gate.admit(0, current[0], 1, step, u, 0, keys.run_id,
                                 signer.tag(1, step, u, 0)), realtime=True)

    for k in range(400):
        current[0] = k
        board.open_step()
        gate.open_step()
        links.pass_message("command", 0, k, lambda k=k: deliver(k))
        for _ in range(10):  # the period passes: what is due comes in
            clock.now += period / 10
            links.release()
        board.close_step()
        applied_steps.append(int(board.u_step[0]))
        assert board.u_applied[0] == board.u_step[0] or board.u_step[0] < 0
    inversions = sum(1 for a, b in itertools.pairwise(arrived) if b < a)
    assert inversions > 20, inversions  # the delay did reorder them
    assert all(b >= a for a, b in itertools.pairwise(applied_steps))
    assert len(set(applied_steps)) > 100  # and the input did follow the answers


def test_random_delays_follow_their_distribution():
    clock = FakeClock()
    for doc, low, high, mean in (
            ({"distribution": "uniform", "min": 0.01, "max": 0.03}, 0.01, 0.03, 0.02),
            ({"distribution": "exponential", "mean": 0.01}, 0.0, np.inf, 0.01),
            ({"distribution": "normal", "mean": 0.02, "stdev": 0.002}, 0.0, np.inf, 0.02)):
        links = Links(parse_links({"measurement": {"random_delay": doc}}, M), clock)
        feed(links, list(range(M)), steps=40, attempts=1)
        delays = np.array([item.due - clock.now for item in links._pending])
        assert delays.min() >= low and delays.max() <= high
        assert delays.mean() == pytest.approx(mean, rel=0.05)


def test_no_filter_passes_everything_at_once_untraced():
    links = run_links(None, "", 0.0, 1, M)
    got = []
    links.pass_message("measurement", 3, 0, lambda: got.append(3))
    assert got == [3] and not links.active and links.traced == 0


# --- runs through the filters --------------------------------------------------------------
def launcher(*args: str) -> list[str]:
    return [sys.executable, "-m", "spm_runtime.launcher", *args]


def lossy_scenario(tmp: Path, links: dict, t_end: float) -> Path:
    doc = yaml.safe_load((config_dir() / "scenarios" / "s2_fault_bus1.yaml").read_text())
    doc.update(name="s2_links", t_end=t_end, runtime={"links": links},
               events=[e for e in doc["events"] if e["t"] <= t_end])
    path = tmp / "s2_links.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def composed_run(scenario: Path, out: Path, *extra: str) -> dict:
    stats = out.with_suffix(".json")
    result = subprocess.run(
        launcher(str(scenario), "--composed", "--output", str(out), "--stats-json", str(stats),
                 "--domain-id", str(free_domain_id()), *extra),
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    return json.loads(stats.read_text())


def attachments(path: Path) -> dict[str, bytes]:
    with path.open("rb") as fh:
        return {a.name: a.data for a in make_reader(fh).iter_attachments()}


@pytest.mark.ros
@pytest.mark.slow
def test_lockstep_is_exact_under_loss_and_delay_and_a_seeded_filter_is_the_same_run_twice(
        tmp_path):
    t_end = 0.3
    scenario = lossy_scenario(tmp_path, LOSSY, t_end)
    runs = [tmp_path / "first.mcap", tmp_path / "second.mcap"]
    figures = [composed_run(scenario, path) for path in runs]
    assert [f["missed_deadlines"] for f in figures] == [0, 0]
    recorded = [read_run(path, allow_incomplete=False) for path in runs]
    reference = run_closed_loop(load_scenario(scenario), config_dir() / "controllers.yaml",
                                kinds=["aec"] * M)  # no filters in the loop: lossless
    for name in ("omega", "bus_v", "e_fd", "u", "q_e"):
        for run in recorded:
            assert np.array_equal(getattr(run, name), getattr(reference, name)), name
    traces = []
    for path in runs:
        files = attachments(path)
        assert json.loads(files[CONFIG_ATTACHMENT])["seed"] == 5
        rows = list(csv.DictReader(io.StringIO(files[TRACE_ATTACHMENT].decode())))
        traces.append({(r["direction"], r["machine"], r["step"]): r["delivered_ns"] == "-1"
                       for r in rows if r["attempt"] == "0" and r["step"] != "0"})
        delivered = [r for r in rows if r["delivered_ns"] not in ("-1", "")]
        waited = [int(r["delivered_ns"]) - int(r["sent_ns"]) for r in delivered
                  if r["direction"] == "measurement"]
        assert min(waited) >= 2_000_000  # the fixed 2 ms delay, at least
    # the same messages lost in both runs (each step's first send of each machine, each way)
    assert traces[0] == traces[1]
    assert len(traces[0]) == 2 * M * round(t_end / 0.01)
    assert 0.05 < np.mean(list(traces[0].values())) < 0.15


@pytest.mark.ros
@pytest.mark.slow
def test_in_realtime_mode_a_command_delay_makes_every_command_late(tmp_path):
    scenario = lossy_scenario(tmp_path, {"command": {"delay": 0.03}}, 0.3)
    figures = composed_run(scenario, tmp_path / "late.mcap", "--mode", "realtime")
    # 30 ms > the 10 ms period: no answer is in time; the late ones are applied (held)
    assert figures["missed_deadlines"] >= 0.9 * M * figures["steps"]
    recorded = read_run(tmp_path / "late.mcap")
    assert np.abs(recorded.u[-1]).max() > 0  # late commands were applied


def test_realtime_pacing_reports_the_lag_distribution():
    """Pacing's summary (the run's done message) gives the lags' p50, p99, p99.9 and max: a
    run of 1000 steps with five 40 ms stalls in a 10 ms period has five overruns, a p50 and
    p99 of its usual lag and a p99.9 and max of the stalls."""
    from spm_runtime.lockstep import Pacing

    pacing = Pacing(0.01)
    assert pacing.percentiles_ms() == {"p50": 0.0, "p99": 0.0, "p99.9": 0.0, "max": 0.0}
    for k in range(1000):
        pacing.started(0.040 if k % 200 == 0 else 0.0005)
    p = pacing.percentiles_ms()
    assert pacing.overruns == 5
    assert p == pytest.approx({"p50": 0.5, "p99": 0.5, "p99.9": 40.0, "max": 40.0})
    assert pacing.summary() == ("realtime: 5 overruns, lag p50 0.50 ms, p99 0.50 ms, "
                                "p99.9 40.00 ms, max lag 40.0 ms")
