"""Bad launcher options are refused before anything starts: exit 2, a message that names the
option, no process started, no log or output directory made (`spm_aec run ...`)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BAD = [
    (["--t-end", "-1"], "--t-end"),
    (["--t-end", "0"], "--t-end"),
    (["--t-end", "nan"], "--t-end"),
    (["--t-end", "inf"], "--t-end"),
    (["--t-end", "0.015"], "t_end"),  # not a multiple of dt_control = 10 ms
    (["--deadline", "-1"], "--deadline"),
    (["--deadline", "nan"], "--deadline"),
    (["--handshake-timeout", "0"], "--handshake-timeout"),
    (["--clock-every", "0"], "--clock-every"),
    (["--domain-id", "500"], "--domain-id"),
    (["--domain-id", "-3"], "--domain-id"),
    (["--output", "run.txt"], "--output"),
    (["--no-record", "--output", "x.mcap"], "--no-record"),
    (["--params", "missing.yaml"], "missing.yaml"),
    (["no_such_scenario"], "no_such_scenario"),
    (["--controller", "pid"], "installed: aec, rnc, none"),
    (["--controller", "aec,7=pid"], "--controller"),
    (["--controller", "aec,99=rnc"], "--controller"),
    (["--controller", "aec,7"], "--controller"),
    (["--t-end", "ten"], "--t-end"),
    (["--deadline", "inf"], "--deadline"),
    (["--deadline", "0"], "--deadline"),
    (["--handshake-timeout", "nan"], "--handshake-timeout"),
    (["--clock-every", "-2"], "--clock-every"),
    (["--domain-id", "102"], "--domain-id"),
    (["--domain-id", "x"], "--domain-id"),
    (["--drop-fraction", "1.5"], "--drop-fraction"),
    (["--drop-fraction", "nan"], "--drop-fraction"),
    (["--dds-profile", "missing.xml"], "missing.xml"),
    (["--discovery", "peers", "--dds-profile", __file__], "--discovery"),
    (["--discovery", "multicast"], "--discovery"),
    (["--no-record", "--recorder", "process"], "--no-record"),
    (["--mode", "fast"], "--mode"),
    (["--spawn", "thread"], "--spawn"),
    (["--respawn", "--composed"], "--respawn"),
    (["--key-file", "missing.key"], "missing.key"),
    (["--deployment", str(Path(__file__).resolve().parents[1] / "config" / "deployments"
                          / "three_hosts.yaml")], "--key-file"),
]


@pytest.mark.parametrize("args,named", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_a_bad_option_is_refused_before_anything_starts(tmp_path: Path, args, named):
    done = subprocess.run([sys.executable, "-m", "spm_runtime.launcher", *args], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stdout + done.stderr
    assert named in done.stderr
    assert "Traceback" not in done.stderr
    assert list(tmp_path.iterdir()) == []  # no runs/, no logs: nothing was started
