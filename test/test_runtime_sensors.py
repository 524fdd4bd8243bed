"""Noisy, late and dropped measurements through real ROS 2: the launched run (simulator, 54
EKF-fed AEC controller processes and the recorder, DDS on loopback, a random domain) gives the
in-process loop's numbers with the same seed, to 1e-9, the recording carries the published
(noisy) measurements, not the plant's, and a replay reproduces the controllers."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
from mcap_fixtures import read_topic

from aec_node.closed_loop import run_closed_loop
from spm_runtime.dds import free_domain_id, ros_environment
from spm_sim import interface
from spm_sim.interface import MachineId
from spm_sim.measurement import MeasurementSet
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario
from spm_sim.sensors import MeasurementModel

pytestmark = [pytest.mark.ros, pytest.mark.slow]

T_END = 0.6  # S2: fault at 0.2 s, cleared at 0.45 s
SENSORS = {"seed": 5, "noise": "standard", "latency_samples": 2, "drop_probability": 0.05,
           "machines": {"machine_03": {"noise": {"v_t": 0.01}, "latency_samples": 0}}}




@pytest.fixture(scope="module")
def noisy_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("noisy")
    doc = yaml.safe_load((config_dir() / "scenarios" / "s2_fault_bus1.yaml").read_text())
    doc.update(name="s2_noisy", t_end=T_END, measurement=SENSORS)
    scenario = tmp / "s2_noisy.yaml"
    scenario.write_text(yaml.safe_dump(doc))
    params = tmp / "ekf.yaml"
    base = yaml.safe_load((config_dir() / "controllers.yaml").read_text())
    base["/**"]["ros__parameters"]["estimator"]["kind"] = "ekf"
    params.write_text(yaml.safe_dump(base))
    out = tmp / "run.mcap"
    result = subprocess.run(
        [sys.executable, "-m", "spm_runtime.launcher", str(scenario), "--controller", "aec",
         "--params", str(params), "--output", str(out), "--domain-id",
         str(free_domain_id())], capture_output=True, text=True, timeout=600)
    return {"result": result, "mcap": out, "scenario": scenario, "params": params}


def test_the_ros_run_with_noise_gives_the_in_process_numbers(noisy_run):
    result = noisy_run["result"]
    assert result.returncode == 0, result.stdout + result.stderr[-4000:]
    assert "missed deadlines 0," in result.stdout  # drops are not missed deadlines
    snapshots = read_topic(noisy_run["mcap"], interface.SNAPSHOT)
    reference = run_closed_loop(load_scenario(noisy_run["scenario"]), noisy_run["params"])
    ros = {name: np.array([getattr(s, name) for s in snapshots])
           for name in ("omega", "bus_v", "e_fd", "u", "q_e", "e_q_prime")}
    assert ros["u"].shape == reference.u.shape
    assert np.abs(ros["u"]).max() > 1e-4
    for name, values in ros.items():
        np.testing.assert_allclose(values, getattr(reference, name), rtol=0, atol=1e-9,
                                   err_msg=name)


def test_the_recording_carries_the_published_measurements(noisy_run):
    """Rebuild the plant's true samples from the snapshots, pass them through the same
    sensors, and find exactly the recorded messages: the noisy values, the drops as
    missing steps."""
    assert noisy_run["result"].returncode == 0
    path = noisy_run["mcap"]
    snapshots = read_topic(path, interface.SNAPSHOT)
    scenario = load_scenario(noisy_run["scenario"])
    sensors = MeasurementModel.from_scenario(scenario)
    published, delivered = [], []
    for s in snapshots:
        theta = np.array(s.bus_theta)[[list(s.bus_numbers).index(b) for b in s.machine_buses]]
        true = MeasurementSet(
            step=s.step, t=s.header.stamp.sec + s.header.stamp.nanosec * 1e-9,
            buses=np.array(s.machine_buses), v_t=np.array(s.bus_v)[
                [list(s.bus_numbers).index(b) for b in s.machine_buses]],
            delta_rel=np.angle(np.exp(1j * (np.array(s.delta) - theta))),
            omega=np.array(s.omega), p_e=np.array(s.p_e), q_e=np.array(s.q_e),
            e_q_prime=np.array(s.e_q_prime), e_fd=np.array(s.e_fd))
        sample = sensors.apply(true)
        published.append(sample.measurements)
        delivered.append(sample.delivered)
    delivered = np.array(delivered)
    assert 0 < (~delivered).sum() < 0.1 * delivered.size
    for j in (1, 3, 20):
        recorded = read_topic(path, MachineId(j).measurement_topic)
        steps = sorted({int(r.step) for r in recorded})
        assert steps == [k for k in range(len(snapshots)) if delivered[k, j - 1]]
        by_step = {int(r.step): r for r in recorded}
        for k in steps[::7]:
            np.testing.assert_allclose(by_step[k].v_t, published[k].v_t[j - 1], rtol=0,
                                       atol=1e-12)
            np.testing.assert_allclose(by_step[k].p_e, published[k].p_e[j - 1], rtol=0,
                                       atol=1e-12)
        # the plant's V_t is not what was published
        assert any(abs(by_step[k].v_t - snapshots[k].bus_v[
            list(snapshots[k].bus_numbers).index(snapshots[k].machine_buses[j - 1])]) > 1e-6
            for k in steps)
    statuses = read_topic(path, MachineId(1).controller_status_topic)
    assert statuses and statuses[-1].estimator_kind == "ekf"
    assert np.isfinite(statuses[-1].e_q_prime_std)


def test_a_replay_of_the_noisy_run_reproduces_the_ekf_controllers(noisy_run, processes):
    """The recorded (noisy, late, partly dropped) measurements replayed into fresh EKF-fed
    controller processes give the recorded commands exactly: the filter is deterministic and
    a dropped step is simply absent for that machine."""
    assert noisy_run["result"].returncode == 0
    proc = processes.start([sys.executable, "-m", "spm_runtime.replay",
                            str(noisy_run["mcap"]), "--machine", "1", "3"],
                           env=ros_environment(free_domain_id()))
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stdout + stderr
    assert stdout.count("identical") == 2, stdout
