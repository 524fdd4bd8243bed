"""A sample of screened contingencies through ROS: the screen's contingency written as a
scenario file and run by the project's launcher (the simulator and 54 controller processes,
real DDS on loopback, recorded to MCAP) gives the offline run's numbers to 1e-9, and the
screen's measures computed from the recording are the screen's own results. One run at a
clearing time the bisection found unstable checks that synchronism is lost at the same
sample through ROS."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml

from aec_node.settings import read_parameters_file
from spm_analysis.runs import read_run
from spm_analysis.screen_task import (
    ScreenOptions,
    ScreenTask,
    contingency_scenario,
    fixed_clearing_measures,
    screen_contingency,
    simulate,
)
from spm_runtime.dds import free_domain_id
from spm_runtime.exit_codes import EXIT_DIVERGED, EXIT_OK
from spm_sim.contingencies import contingency_set
from spm_sim.interface import machine_names
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SCENARIO = "s2_fault_bus1"
OPTIONS = ScreenOptions(t_end=3.5, cct_t_end=1.5, cct_bracket=(0.05, 0.3), cct_tol=0.025)
SAMPLE = [("n-1", "n-1:89-92:1", "aec"), ("bus-faults", "bus_fault:10", "rnc")]
MEASURES = ("stable", "max_angle_dev_deg", "sigma_env", "zeta_min", "v_min_post",
            "v_recovery_s", "efd_effort", "efd_max", "u_max_abs")
CHANNELS = ("delta", "omega", "bus_v", "e_fd", "u")


def task_of(set_name: str, cid: str, kind: str) -> ScreenTask:
    base = load_scenario(SCENARIO)
    c = contingency_set(set_name, base).select([cid]).contingencies[0]
    return ScreenTask(base, c, kind, read_parameters_file(config_dir() / "controllers.yaml"),
                      OPTIONS)


def ros_run(task: ScreenTask, t_clear: float, t_end: float, tmp_path) -> tuple[object, int]:
    sc = contingency_scenario(task, t_clear, t_end)
    path = tmp_path / f"{sc.name}.yaml"
    path.write_text(yaml.safe_dump(sc.to_document(), sort_keys=False))
    out = tmp_path / f"{sc.name}.mcap"
    result = subprocess.run(
        [sys.executable, "-m", "spm_runtime.launcher", str(path), "--controller",
         task.controller, "--output", str(out), "--domain-id", str(free_domain_id())],
        capture_output=True, text=True, timeout=600)
    assert out.is_file(), result.stderr[-3000:]
    return read_run(out), result.returncode


def assert_same_run(ros, offline) -> None:
    assert len(ros.t) == len(offline.t)
    for name in CHANNELS:
        np.testing.assert_allclose(getattr(ros, name), getattr(offline, name), rtol=0,
                                   atol=1e-9, err_msg=name)


@pytest.mark.parametrize(("set_name", "cid", "kind"), SAMPLE)
def test_a_screened_contingency_through_ros_gives_the_screens_numbers(tmp_path, set_name,
                                                                      cid, kind):
    task = task_of(set_name, cid, kind)
    row = screen_contingency(task)
    assert not row["error"] and row["stable"]
    ros, code = ros_run(task, OPTIONS.t_clear, OPTIONS.t_end, tmp_path)
    assert code == EXIT_OK
    assert_same_run(ros, simulate(task, OPTIONS.t_clear, OPTIONS.t_end))
    measured = fixed_clearing_measures(task, ros)
    for name in MEASURES:
        assert measured[name] == pytest.approx(row[name], rel=0, abs=1e-9), name


def test_loss_of_synchronism_at_the_bisections_unstable_point_is_the_same_through_ros(
        tmp_path):
    task = task_of("bus-faults", "bus_fault:89", "aec")
    row = screen_contingency(task)
    offline = simulate(task, row["cct_hi"], OPTIONS.cct_t_end)
    assert offline.diverged is not None  # the bisection's unstable side
    ros, code = ros_run(task, row["cct_hi"], OPTIONS.cct_t_end, tmp_path)
    assert code == EXIT_DIVERGED and ros.final_state == "diverged"
    assert_same_run(ros, offline)
    # the simulator's status names the same time and machine (its stamp is the last sample)
    lost = machine_names(offline.diverged["machines"][:1])[0]
    assert f"t={offline.diverged['t']:.4f} s" in ros.final_message and lost in ros.final_message
