"""The contingency screen end to end, offline: the engine (serial and Dask, a worker killed),
the Parquet store (resume, one row per key), the command (report, bad input).

Small options keep each task about a second: 3.5 s damping runs, CCT runs to 1.5 s, a 25 ms
bisection in [50, 300] ms. The CCT itself is checked against an analytic oracle in
test_screen_cct.py; the same numbers through ROS in test_screen_ros.py.
"""

from __future__ import annotations

import logging
import os
import signal

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from distributed import Client, LocalCluster

from aec_node.closed_loop import ControllerBank
from aec_node.settings import read_parameters_file
from spm_analysis import screen
from spm_analysis.screen_engine import run_tasks
from spm_analysis.screen_store import ResultStore
from spm_analysis.screen_task import (
    ScreenOptions,
    ScreenTask,
    code_text,
    contingency_scenario,
    screen_contingency,
    simulate,
)
from spm_sim.contingencies import contingency_set
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario
from spm_sim.simulator import run

SCENARIO = "s2_fault_bus1"
OPTIONS = ScreenOptions(t_end=3.5, cct_t_end=1.5, cct_bracket=(0.05, 0.3), cct_tol=0.025)
OPTION_ARGS = ["--t-end", "3.5", "--cct-t-end", "1.5", "--cct-bracket", "0.05", "0.3",
               "--cct-tol", "0.025"]
IDS = ["bus_fault:89", "bus_fault:10", "n-1:89-92:1"]
RUN_FACTS = ("cpu_s", "wall_s", "worker", "finished_unix")  # where and how long, not results


@pytest.fixture(scope="module")
def base():
    return load_scenario(SCENARIO)


@pytest.fixture(scope="module")
def parameters():
    return read_parameters_file(config_dir() / "controllers.yaml")


def make_tasks(base, parameters, ids=IDS, kinds=("none", "aec")) -> list[ScreenTask]:
    sets = {i.split(":")[0]: None for i in ids}
    found = []
    for name in sets:
        set_name = "bus-faults" if name == "bus_fault" else name
        cs = contingency_set(set_name, base)
        found += cs.select([i for i in ids if i.startswith(name)]).contingencies
    order = {i: k for k, i in enumerate(ids)}
    found.sort(key=lambda c: order[c.id])
    return [ScreenTask(base, c, k, parameters, OPTIONS) for c in found for k in kinds]


def results(rows) -> dict[str, dict]:
    return {r["key"]: {k: v for k, v in r.items() if k not in RUN_FACTS} for r in rows}


def assert_same_results(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        for col, va in a[key].items():
            vb = b[key][col]
            if isinstance(va, float) and np.isnan(va):
                assert isinstance(vb, float) and np.isnan(vb), (key, col, vb)
            else:
                assert va == vb, (a[key]["contingency"], a[key]["controller"], col, va, vb)


@pytest.fixture(scope="module")
def serial(base, parameters, tmp_path_factory):
    store = ResultStore(tmp_path_factory.mktemp("serial"))
    report = run_tasks(make_tasks(base, parameters), store, workers=0)
    return store, report


def test_a_serial_screen_stores_one_result_per_task(serial):
    store, report = serial
    rows = store.read_rows()
    assert report.engine == "serial" and report.stored == len(rows) == 6
    assert not any(r["error"] for r in rows)
    by = {(r["contingency"], r["controller"]): r for r in rows}
    # the CCT is a grid point of the bisection, and the stable side of the bracket
    for r in rows:
        assert r["cct_censored"] == "" and r["cct_hi"] - r["cct"] == pytest.approx(0.025)
        assert r["stable"] and np.isfinite(r["sigma_env"]) and r["cct_runs"] >= 2
    # the AEC within a 0.1 pu band cleared bus 89 sooner than the IEEE exciters (141 against
    # 159 ms); with the shipped field forcing, on this coarser grid, not sooner
    assert by[("bus_fault:89", "aec")]["cct"] >= by[("bus_fault:89", "none")]["cct"]


def test_two_dask_workers_give_the_serial_results_bit_for_bit(serial, base, parameters,
                                                              tmp_path):
    store = ResultStore(tmp_path)
    report = run_tasks(make_tasks(base, parameters), store, workers=2)
    assert report.engine == "LocalCluster(2 workers)" and report.workers == 2
    rows = store.read_rows()
    assert len({r["worker"] for r in rows}) == 2  # both took part
    assert_same_results(results(rows), results(serial[0].read_rows()))


def test_a_worker_killed_mid_screen_costs_nothing_and_every_result_is_stored_once(
        serial, base, parameters, tmp_path):
    tasks = make_tasks(base, parameters, kinds=("none", "aec", "rnc"))
    killed = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)

        def kill_one(_row):
            if not killed:  # the other worker is busy: its task is lost and run again
                pid = next(iter(pids.values()))
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        store = ResultStore(tmp_path)
        report = run_tasks(tasks, store, scheduler=cluster.scheduler_address,
                           on_result=kill_one)
    assert killed
    assert report.stored == len(tasks) == 9
    raw = [row for part in store.parts() for row in pq.read_table(part).to_pylist()]
    assert sorted(r["key"] for r in raw) == sorted(t.key for t in tasks)  # each once
    assert_same_results({k: v for k, v in results(raw).items() if v["controller"] != "rnc"},
                        results(serial[0].read_rows()))


def test_the_command_screens_reports_and_a_rerun_computes_only_what_is_missing(tmp_path,
                                                                              caplog):
    args = [SCENARIO, "--set", "bus-faults", "--controllers", "none,aec", "--out",
            str(tmp_path), "--workers", "0", *OPTION_ARGS, "--only", "bus_fault:89"]
    assert screen.main(args) == 0
    first = ResultStore(tmp_path / "results").read_rows()
    assert len(first) == 2
    report = (tmp_path / "report.md").read_text()
    assert "| AEC | 1 |" in report and "Against the IEEE exciters" in report
    for fig in ("cct_ecdf", "cct_difference", "sigma_env"):
        assert (tmp_path / "figures" / f"{fig}.png").stat().st_size > 1000
    caplog.clear()
    caplog.set_level(logging.INFO, logger="spm_aec.screen")
    assert screen.main([*args, "bus_fault:10"]) == 0  # --only extends: 89 and 10
    assert "2 of 4 tasks already stored" in caplog.text
    rows = ResultStore(tmp_path / "results").read_rows()
    assert len(rows) == 4
    kept = {r["key"]: r["finished_unix"] for r in rows}
    assert all(kept[r["key"]] == r["finished_unix"] for r in first)  # not computed again
    definition = yaml.safe_load((tmp_path / "screen.json").read_text())
    assert definition["engine"]["submitted"] == 2 and definition["engine"]["skipped"] == 2
    # --prune with the first screen's tasks alone: bus 10's rows go, bus 89's stay as they were
    assert screen.main([*args, "--report-only", "--prune"]) == 0
    pruned = ResultStore(tmp_path / "results")
    assert len(pruned.parts()) == 1
    assert {r["key"]: r["finished_unix"] for r in pruned.read_rows()} == {
        r["key"]: r["finished_unix"] for r in first}


def test_a_unit_trip_is_screened_without_a_cct_and_without_the_tripped_unit(tmp_path):
    # gen-trip: no clearing event, so no CCT; the tripped unit's frozen rotor (the COI's
    # frequency drifts: no governors) is no part of the angle and damping measures
    args = [SCENARIO, "--set", "gen-trip", "--controllers", "none,aec", "--out",
            str(tmp_path), "--workers", "0", *OPTION_ARGS, "--only", "gen_trip:10:1"]
    assert screen.main(args) == 0
    rows = {r["controller"]: r for r in ResultStore(tmp_path / "results").read_rows()}
    assert rows.keys() == {"none", "aec"}
    for r in rows.values():
        assert not r["error"] and not r["is_fault"] and r["stable"]
        assert r["cct_runs"] == 0 and np.isnan(r["cct"]) and r["cct_censored"] == ""
        assert np.isfinite(r["sigma_env"]) and np.isfinite(r["v_min_post"])
        assert r["max_angle_dev_deg"] < 120.0  # with the frozen unit in: hundreds of °
    report = (tmp_path / "report.md").read_text()
    assert "critical clearing time does not apply and is not searched" in report
    assert "clears a fault" not in report


@pytest.mark.parametrize(("extra", "message"), [
    (["--set", "CONTINGENCIES"], "bus 4242 does not exist"),
    (["--set", "n-2"], "unknown contingency set 'n-2'"),
    (["--set", "n-1", "--only", "n-1:1-999:1"], "no contingency 'n-1:1-999:1'"),
    (["--set", "n-1", "--t-clear", "-1"], "t_clear must be >= 0"),
    (["--set", "n-1", "--params", "PARAMS"], "unknown key"),
])
def test_bad_input_is_a_clear_error_before_any_task(tmp_path, capsys, extra, message):
    bad_set = tmp_path / "mine.yaml"
    bad_set.write_text(yaml.safe_dump({"contingencies": [
        {"id": "ok", "start": [{"kind": "bus_fault", "bus": 1}]},
        {"id": "far", "start": [{"kind": "bus_fault", "bus": 4242}]}]}))
    bad_params = tmp_path / "params.yaml"
    bad_params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"aec": {"c9": 1}}}}))
    extra = [str(bad_set) if a == "CONTINGENCIES" else str(bad_params) if a == "PARAMS"
             else a for a in extra]
    out = tmp_path / "out"
    assert screen.main([SCENARIO, "--out", str(out), "--workers", "0", *extra]) == 2
    assert message in capsys.readouterr().err
    assert not (out / "results").exists() or not list((out / "results").iterdir())


def test_an_unknown_controller_kind_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as info:
        screen.main([SCENARIO, "--set", "n-1", "--out", "x", "--controllers", "aec,pss"])
    assert info.value.code == 2
    assert "controller kinds are" in capsys.readouterr().err


def test_an_error_row_is_kept_but_computed_again_and_the_good_row_wins(tmp_path):
    store = ResultStore(tmp_path)
    store.add({"key": "k1", "contingency": "c", "controller": "aec", "error": "boom"})
    store.flush()
    again = ResultStore(tmp_path)
    assert "k1" not in again.done and len(again.read_rows()) == 1
    again.add({"key": "k1", "contingency": "c", "controller": "aec", "error": "", "cct": 0.1})
    assert not again.add({"key": "k1", "contingency": "c", "controller": "aec", "error": ""})
    again.flush()
    rows = ResultStore(tmp_path).read_rows()
    assert len(rows) == 1 and rows[0]["cct"] == 0.1 and not rows[0]["error"]
    (tmp_path / ".part-x.parquet.tmp").write_bytes(b"half a file")  # a write cut short
    assert len(ResultStore(tmp_path).read_rows()) == 1


def test_kind_none_without_controller_objects_is_the_bank_of_none_controllers(base,
                                                                              parameters):
    """Self-consistency: the screen runs kind none with u held at 0; 54 NoControllers give
    the same trajectory bit for bit."""
    task = make_tasks(base, parameters, ids=["n-1:89-92:1"], kinds=("none",))[0]
    sc = contingency_scenario(task, 0.1, 1.0)
    with_bank = run(sc, ControllerBank.build(sc, task.settings_of()), "none")
    without = simulate(task, 0.1, 1.0)
    for name in ("delta", "omega", "bus_v", "e_fd", "e_q_prime"):
        assert np.array_equal(getattr(with_bank, name), getattr(without, name)), name


def test_a_task_row_has_every_column_and_the_task_key_is_its_identity(base, parameters):
    a, b = make_tasks(base, parameters, ids=["bus_fault:89"])
    assert a.key != b.key  # another controller
    changed = ScreenTask(a.base, a.contingency, a.controller, {"/**": {}}, a.options)
    assert changed.key == a.key  # kind none has no parameters
    aec_changed = ScreenTask(b.base, b.contingency, b.controller, {"/**": {}}, b.options)
    assert aec_changed.key != b.key
    row = screen_contingency(a)
    assert row["key"] == a.key and not row["error"]


def test_the_code_digest_ignores_comments_and_docstrings_not_code(tmp_path):
    a, b, c = (tmp_path / f"{n}.py" for n in "abc")
    a.write_text('"""Module."""\n\ndef f(x):\n    """Doc."""\n    return x + 1  # one\n')
    b.write_text('"""Another text."""\n# a comment\n\ndef f(x):\n    return x + 1\n')
    c.write_text('def f(x):\n    return x + 2\n')
    assert code_text(a) == code_text(b) != code_text(c)
