"""A screen on a real Dask cluster across hosts: three network namespaces on a bridge, the
scheduler on one (`dask scheduler`), a worker on each of the other two (`dask worker`), TCP
between them, and the screen command on the scheduler's host with --scheduler. Its results
equal the serial screen's bit for bit. Root only (CI runs as root): skipped when not root and
not under CI; under CI a namespace that cannot be made is a failure."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from netns import ip, make_hosts
from test_screen import IDS, OPTION_ARGS, OPTIONS, assert_same_results, results

from aec_node.settings import read_parameters_file
from spm_analysis.screen_engine import run_tasks
from spm_analysis.screen_store import ResultStore
from spm_analysis.screen_task import ScreenTask
from spm_sim.contingencies import contingency_set
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario

pytestmark = [pytest.mark.slow]

SCENARIO = "s2_fault_bus1"
PORT = 8786
WORKERS = ("w1", "w2")
DASK = str(Path(sys.executable).with_name("dask"))


@pytest.fixture
def hosts():
    net = make_hosts(["sched", *WORKERS])
    yield net
    net.remove()


def test_a_screen_on_a_cluster_across_hosts_gives_the_serial_results(hosts, tmp_path):
    address = f"tcp://{hosts.addresses['sched']}:{PORT}"
    logs = {name: (tmp_path / f"{name}.log").open("w") for name in ("sched", *WORKERS)}
    procs = [subprocess.Popen(hosts.command("sched", [
        DASK, "scheduler", "--host", hosts.addresses["sched"], "--port", str(PORT),
        "--no-dashboard"]), stdout=logs["sched"], stderr=subprocess.STDOUT)]
    procs += [subprocess.Popen(hosts.command(w, [
        DASK, "worker", address, "--nthreads", "1", "--nworkers", "1", "--name", w,
        "--host", hosts.addresses[w], "--no-dashboard"]), stdout=logs[w],
        stderr=subprocess.STDOUT) for w in WORKERS]
    try:
        ready = subprocess.run(hosts.command("sched", [
            sys.executable, "-c", f"from distributed import Client; "
            f"Client('{address}', timeout=60).wait_for_workers(2, timeout=60)"]),
            capture_output=True, text=True, timeout=120)
        assert ready.returncode == 0, ready.stderr[-2000:]
        out = tmp_path / "out"
        screen = subprocess.run(hosts.command("sched", [
            sys.executable, "-m", "spm_analysis.cli", "screen", SCENARIO, "--set", "bus-faults",
            "--only", *[i for i in IDS if i.startswith("bus_fault")], "--controllers",
            "none,aec", "--out", str(out), "--scheduler", address, *OPTION_ARGS]),
            capture_output=True, text=True, timeout=600)
        assert screen.returncode == 0, screen.stderr[-3000:]
        # each host's worker computed some of the results (a row names its process)
        pids = {w: set(ip("netns", "pids", hosts.namespaces[w]).stdout.split())
                for w in WORKERS}
        rows = ResultStore(out / "results").read_rows()
        for w in WORKERS:
            assert any(r["worker"].rsplit(":", 1)[1] in pids[w] for r in rows), w
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in logs.values():
            f.close()
    base = load_scenario(SCENARIO)
    params = read_parameters_file(config_dir() / "controllers.yaml")
    cs = contingency_set("bus-faults", base).select([i for i in IDS if i.startswith("bus")])
    serial = ResultStore(tmp_path / "serial")
    run_tasks([ScreenTask(base, c, k, params, OPTIONS) for c in cs.contingencies
               for k in ("none", "aec")], serial, workers=0)
    assert_same_results(results(ResultStore(out / "results").read_rows()),
                        results(serial.read_rows()))
