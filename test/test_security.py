"""Commands that cannot be forged, with real processes: a foreign rclpy node on the run's domain
(test/intruder.py) against the simulator and the controllers (docs/security.md)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap_fixtures import read_topic

from aec_node.closed_loop import run_closed_loop
from aec_node.settings import read_parameters_file
from spm_analysis.runs import read_run
from spm_runtime.auth import RunKeys, write_key_file
from spm_runtime.dds import free_domain_id, ros_environment
from spm_runtime.lockstep import input_limits
from spm_runtime.mcap_format import MESSAGE_LAYOUT
from spm_sim import interface
from spm_sim.interface import MachineId
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario
from spm_sim.simulator import unit_field_limits
from spm_sim.trajectory import Trajectory

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HERE = Path(__file__).resolve().parent
SCENARIO = "s2_fault_bus1"
PARAMS = config_dir() / "controllers.yaml"
N_MACHINES = 54
VICTIM = 7




def start_intruder(env: dict[str, str], *args: str) -> subprocess.Popen:
    """The foreign node, started and ready (its node exists) before anything else."""
    proc = subprocess.Popen([sys.executable, str(HERE / "intruder.py"), *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr.readline().strip() == "ready"
    return proc


def finish(proc: subprocess.Popen, timeout: float = 120) -> dict:
    stdout, stderr = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, stderr[-3000:]
    return json.loads(stdout.strip().splitlines()[-1])


def run_beside_intruder(out: Path, t_end: float, mode: str, *intruder_args: str,
                        launcher_args: tuple[str, ...] = ()
                        ) -> tuple[subprocess.CompletedProcess, dict]:
    """A composed run of SCENARIO recorded to ``out`` with the foreign node of ``mode``
    (test/intruder.py) on its domain all through it: the completed run and what the node
    says it sent."""
    domain = free_domain_id()
    intruder = start_intruder(ros_environment(domain, many_participants=True), mode,
                              *intruder_args)
    try:
        run = subprocess.run(
            [sys.executable, "-m", "spm_runtime.launcher", SCENARIO, "--composed", "--t-end",
             str(t_end), *launcher_args, "--output", str(out), "--domain-id", str(domain)],
            capture_output=True, text=True, timeout=600)
        sent = finish(intruder)
    finally:
        if intruder.poll() is None:
            intruder.kill()
            intruder.communicate()
    assert run.returncode == 0, run.stdout + run.stderr[-3000:]
    assert "outcome: completed" in run.stdout
    return run, sent


def closed_loop(t_end: float) -> Trajectory:
    """The in-process closed loop of SCENARIO to t_end, AEC on every machine."""
    return run_closed_loop(load_scenario(SCENARIO).with_horizon(t_end), PARAMS,
                           kinds=["aec"] * N_MACHINES)


def assert_closed_loop_numbers(snapshots: list, reference: Trajectory, names: tuple[str, ...],
                               where: str = "") -> None:
    for name in names:
        ros = np.array([getattr(s, name) for s in snapshots])
        np.testing.assert_allclose(ros, getattr(reference, name), rtol=0, atol=1e-9,
                                   err_msg=f"{where}{name}")


def test_forged_replayed_and_other_runs_commands_are_never_applied_and_are_reported(tmp_path):
    """The intruder publishes, at every step it sees, commands for the victim's machine and that
    step with u = 1 pu (a key of its own, the run's id), another run's validly tagged command,
    and the genuine command of 40 steps before. None is applied: the run is the in-process
    closed loop to 1e-9; every kind is counted and reported on /grid/events."""
    t_end = 4.0
    out = tmp_path / "attacked.mcap"
    _, sent = run_beside_intruder(out, t_end, "attack", str(VICTIM))
    assert sent["steps_seen"] > 30 and sent["replayed"] > 5, sent
    statuses = read_topic(out, interface.STATUS)
    final = statuses[-1]
    assert final.state == interface.STATE_DONE
    assert final.intrusions > 0.5 * (sent["forged"] + sent["other_run"] + sent["replayed"])
    assert any(VICTIM in s.intruded_now for s in statuses)
    assert all(set(s.intruded_now) <= {VICTIM} for s in statuses)
    reports = [e.description for e in read_topic(out, interface.EVENTS)
               if e.kind == interface.EVENT_INTRUSION]
    for why in ("invalid tag", "another run's", "replay of step"):
        assert any(f"machine {VICTIM}: refused a command, {why}" in r for r in reports), why
    # not one of them changed anything: the run is the in-process closed loop
    snapshots = read_topic(out, interface.SNAPSHOT)
    assert_closed_loop_numbers(snapshots, closed_loop(t_end), ("u", "omega", "bus_v", "e_fd"))
    assert not np.any(np.array([s.u[VICTIM - 1] for s in snapshots]) == 1.0)  # forged u = 1


def test_forged_replayed_and_other_runs_samples_are_never_used_and_are_reported(tmp_path):
    """The forged-command test, done for measurements: the intruder publishes on the victim's
    measurement topic, at every step it sees, a sample of another run (validly tagged for that
    run), the genuine sample with v_t changed (its tag no longer fits), a sample with the
    right run id and a made-up tag, and the genuine sample of 40 steps before. The controller
    answers none: the run is the in-process closed loop to 1e-9; it counts them in its status
    and reports each kind on /grid/events."""
    t_end = 4.0
    out = tmp_path / "forged_samples.mcap"
    _, sent = run_beside_intruder(out, t_end, "forge", str(VICTIM))
    assert sent["steps_seen"] > 30 and sent["replayed"] > 5, sent
    # not one of them was used: the run is the in-process closed loop
    snapshots = read_topic(out, interface.SNAPSHOT)
    assert_closed_loop_numbers(snapshots, closed_loop(t_end), ("u", "omega", "bus_v", "e_fd"))
    # the victim's controller counted them (its status) and reported every kind (events)
    run_id = bytes(snapshots[0].run_id)
    statuses = [s for s in read_topic(out, MachineId(VICTIM).controller_status_topic)]
    assert statuses and all(bytes(s.run_id) == run_id for s in statuses)
    forged = sent["other_run"] + sent["bad_tag"] + sent["made_up_tag"] + sent["replayed"]
    assert 0 < statuses[-1].intrusions <= forged
    assert statuses[-1].intrusions >= sent["replayed"]  # a fraction, whatever the timing
    others = [read_topic(out, MachineId(j).controller_status_topic)[-1].intrusions
              for j in (1, 20, 54)]
    assert others == [0, 0, 0]  # only the victim's topic carried them
    reports = [e for e in read_topic(out, interface.EVENTS)
               if e.kind == interface.EVENT_MEASUREMENT_INTRUSION]
    texts = [e.description for e in reports]
    for why in ("another run's", "invalid tag", "replay of step"):
        assert any(f"machine {VICTIM}: refused a measurement, {why}" in r for r in texts), why
    assert all(bytes(e.run_id) == run_id for e in reports)
    assert all(bytes(s.run_id) == run_id for s in read_topic(out, interface.STATUS))
    assert read_run(out).metadata.layout == MESSAGE_LAYOUT


def test_the_recorder_and_the_launcher_ignore_and_count_another_runs_messages(tmp_path):
    """Another run's /grid/snapshot, /grid/events and /grid/status (a final status among them)
    on the domain all through a run recorded by the recorder process: the file holds none of
    them, the run is not cut short by the foreign final status, and both say how many they
    ignored."""
    t_end = 2.0
    out = tmp_path / "recorded.mcap"
    run, sent = run_beside_intruder(out, t_end, "grid", launcher_args=("--recorder", "process"))
    assert "steps 200," in run.stdout
    assert "/grid/status messages of another run on the domain" in run.stdout
    assert sent["messages"] > 30, sent
    run_id = bytes.fromhex(read_run(out).metadata.run_id)
    for topic in (interface.SNAPSHOT, interface.EVENTS, interface.STATUS):
        msgs = read_topic(out, topic)
        assert msgs and all(bytes(m.run_id) == run_id for m in msgs), topic
    assert [s.step for s in read_topic(out, interface.SNAPSHOT)] == list(range(201))
    log = (out.with_suffix(".logs") / "recorder.log").read_text()
    assert "messages of another run (/grid/events " in log, log[-2000:]


def test_two_runs_forced_onto_one_domain_do_not_touch_each_other(tmp_path):
    """Two runs on the same ROS domain (each its own run id and keys): each one's controllers
    ignore the other's samples, each simulator refuses the other's commands; both runs are the
    in-process closed loop to 1e-9."""
    # long enough that the two runs' lockstep phases overlap whatever their start-ups: a
    # composed run steps at ~300 steps/s, so 3 s of S2 was about 1 s of running, less than
    # the spread of two start-ups (1.5-3.8 s), and the runs sometimes never met
    t_end = 10.0
    domain = free_domain_id()
    outs = [tmp_path / f"run{k}.mcap" for k in (1, 2)]
    runs = [subprocess.Popen(
        [sys.executable, "-m", "spm_runtime.launcher", SCENARIO, "--composed", "--t-end",
         str(t_end), "--output", str(out), "--domain-id", str(domain)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for out in outs]
    results = [run.communicate(timeout=600) for run in runs]
    for run, (stdout, stderr) in zip(runs, results, strict=True):
        assert run.returncode == 0, stdout + stderr[-3000:]
    reference = closed_loop(t_end)
    intrusions = []
    for out in outs:
        assert_closed_loop_numbers(read_topic(out, interface.SNAPSHOT), reference,
                                   ("u", "omega", "bus_v"), where=f"{out.name}: ")
        intrusions.append(read_topic(out, interface.STATUS)[-1].intrusions)
    assert sum(intrusions) > 0, intrusions  # they did run at the same time, and saw each other


def test_an_input_beyond_the_plant_limit_is_clamped_and_reported(tmp_path, ros_env, processes):
    """Even validly tagged (the run's key), u = 50 pu on machine 7 reaches the plant as its
    configured limit (with the shipped field forcing, the span of its field circuit); counted
    and reported."""
    sc = load_scenario(SCENARIO)
    limit = input_limits(read_parameters_file(PARAMS), ["aec"] * N_MACHINES, unit_field_limits(
        sc.case, sc.dynamics, sc.machine_model, sc.load_scale))[VICTIM - 1]
    assert 0.1 < limit < 50.0
    key = write_key_file(tmp_path / "run.key", RunKeys.fresh())
    out = tmp_path / "clamped.mcap"
    insider = start_intruder(ros_env, "insider", str(key), str(VICTIM), "50.0")
    sim = processes.start(
        [sys.executable, "-m", "spm_runtime.simulator_node", "--ros-args", "-p",
         f"scenario:={SCENARIO}", "-p", "t_end:=0.2", "-p", f"auth.key_file:={key}",
         "-p", f"record:={out}", "-p", f"parameters_file:={PARAMS}"], ros_env)
    assert sim.wait(timeout=300) == 0, sim.stderr.read()[-3000:]
    assert finish(insider)["commands"] >= 20 * N_MACHINES
    snapshots = read_topic(out, interface.SNAPSHOT)
    u = np.array([s.u for s in snapshots])
    assert np.all(u[1:, VICTIM - 1] == limit)  # from the first step after the handshake on
    assert np.all(np.delete(u, VICTIM - 1, axis=1) == 0.0)
    statuses = read_topic(out, interface.STATUS)
    assert statuses[-1].clamped >= 20
    assert any(list(s.clamped_now) == [VICTIM] for s in statuses)
    clamps = [e for e in read_topic(out, interface.EVENTS) if e.kind == interface.EVENT_CLAMPED]
    assert len(clamps) == 1  # reported when it starts, counted every step
    assert f"u = 50 pu clamped to the plant's limit {limit:g} pu" in clamps[0].description


def test_a_controller_ignores_another_runs_samples_and_tags_its_answers(tmp_path, ros_env,
                                                                        processes):
    key = write_key_file(tmp_path / "run.key", RunKeys.fresh())
    processes.start([sys.executable, "-m", "spm_runtime.controller_node", "--ros-args",
                     "-r", "__ns:=/machine_03", "-p", "machine_index:=3",
                     "-p", f"auth.key_file:={key}"], ros_env)
    answers = finish(start_intruder(ros_env, "samples", str(key), "3"))
    assert set(answers) == {"1"}  # the other run's sample (step 0) was never answered
    assert answers["1"]["valid_tag"] and answers["1"]["run_id"] == key_run_id(key)


def key_run_id(path: Path) -> str:
    return json.loads(path.read_text())["run_id"]


def test_a_process_without_a_usable_key_file_refuses_to_start(tmp_path, ros_env):
    loose = tmp_path / "loose.key"
    write_key_file(loose, RunKeys.fresh())
    loose.chmod(0o644)
    for module, key, expected in (("controller_node", "", "auth.key_file is required"),
                                  ("controller_node", str(loose), "chmod 600"),
                                  ("simulator_node", str(tmp_path / "none.key"), "none.key")):
        started = time.monotonic()
        key_args = ["-p", f"auth.key_file:={key}"] if key else []  # "": not given
        done = subprocess.run(
            [sys.executable, "-m", f"spm_runtime.{module}", "--ros-args", "-p",
             "machine_index:=3", *key_args], env=ros_env,
            capture_output=True, text=True, timeout=120)
        assert done.returncode == 2, done.stderr
        assert expected in done.stderr and "Traceback" not in done.stderr
        assert time.monotonic() - started < 60
