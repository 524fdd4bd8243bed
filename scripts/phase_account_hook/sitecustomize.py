"""Phase account of a launched run (scripts/phase_account.py puts this directory first on the
run's PYTHONPATH; nothing else uses it).

In each process of the run, once spm_runtime.simulator_node or spm_runtime.controller_node is
imported, some of its methods are wrapped to add up their thread CPU (time.thread_time_ns) and
wall time (time.perf_counter_ns); every REPORT_EVERY steps the process prints its totals as one
line, ``PHASE-ACCOUNT <json>``, to its log. The wrappers cost a frame and two clock pairs per
call, which the account reports as phase "timer". Being first on the path, this module
takes the place of the interpreter's own sitecustomize in the profiled run's processes
(Debian's only installs apport's exception hook when apport is there).
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import json
import sys
import time

REPORT_EVERY = 500
ACCOUNT: dict[str, list[int]] = {}  # phase -> [thread CPU ns, wall ns, calls]
_cpu, _wall = time.thread_time_ns, time.perf_counter_ns


def _report(steps: int) -> None:
    print("PHASE-ACCOUNT " + json.dumps({"steps": steps, "phases": ACCOUNT}), flush=True)


def _timed(owner: type, name: str, phase: str, counts_steps: bool = False) -> None:
    fn = getattr(owner, name)
    slot = ACCOUNT.setdefault(phase, [0, 0, 0])
    timer = ACCOUNT.setdefault("timer", [0, 0, 0])

    def wrapper(*args, **kwargs):
        c0, w0 = _cpu(), _wall()
        try:
            return fn(*args, **kwargs)
        finally:
            c1, w1 = _cpu(), _wall()
            slot[0] += c1 - c0
            slot[1] += w1 - w0
            slot[2] += 1
            timer[0] += _cpu() - c1  # one more reading: what a pair costs
            timer[2] += 1
            if counts_steps and slot[2] % REPORT_EVERY == 0:
                _report(slot[2])

    wrapper.__wrapped__ = fn
    setattr(owner, name, wrapper)


def _simulator() -> None:
    from spm_runtime.simulator_node import SimulatorNode
    from spm_runtime.wire import MeasurementEncoder
    from spm_sim.simulator import Simulator

    _timed_all([
        (SimulatorNode, "publish_sample", "simulator: publish the samples"),  # counts steps
        (MeasurementEncoder, "encode", "simulator: sample images, tags included"),
        (SimulatorNode, "collect_commands", "simulator: collect the commands"),
        (SimulatorNode, "publish_snapshot", "simulator: snapshot"),
        (SimulatorNode, "publish_reports", "simulator: reports"),
        (SimulatorNode, "publish_status", "simulator: status"),
        (SimulatorNode, "publish_new_events", "simulator: events"),
        (Simulator, "advance", "simulator: DAE advance")])
    from spm_runtime.lockstep import RunRecording

    # the recording (phase_account.py --record): its writes, and its batches where it has them
    _timed_all([(RunRecording, name, f"simulator: recording, {name}") for name in
                ("write_measurement", "write_command", "write", "flush")
                if hasattr(RunRecording, name)], counts_steps=False)


def _controller() -> None:
    from rclpy.publisher import Publisher

    from aec_node.base import LocalController
    from spm_runtime.controller_node import ControllerNode
    from spm_runtime.sample_gate import SampleGate
    from spm_runtime.spin import TakeLoop
    from spm_runtime.wire import CommandEncoder, MeasurementDecoder

    _timed_all([
        (ControllerNode, "on_bytes", "controller: on_bytes (all below)"),  # counts steps
        # with --controller-loop waitset only: the default answers in the DDS thread
        (TakeLoop, "spin_once", "controller: loop pass (all below)"),
        (MeasurementDecoder, "decode", "controller: decode"),
        (SampleGate, "refusal", "controller: sample check (run id, tag)"),
        (LocalController, "update", "controller: update"),
        (CommandEncoder, "encode", "controller: command bytes"),
        (Publisher, "publish", "controller: publish (command, status)"),
        (ControllerNode, "publish_status", "controller: status")])


def _timed_all(table: list[tuple[type, str, str]], counts_steps: bool = True) -> None:
    """Wrap each (class, method, phase); the first one's calls count the steps, if
    counts_steps."""
    for k, (owner, name, phase) in enumerate(table):
        _timed(owner, name, phase, counts_steps=counts_steps and k == 0)


PATCHES = {"spm_runtime.simulator_node": _simulator, "spm_runtime.controller_node": _controller}


class _AfterImport(importlib.abc.MetaPathFinder):
    """Applies a patch once its module has been imported (and executed)."""

    def find_spec(self, fullname, path, target=None):
        if fullname not in PATCHES:
            return None
        sys.meta_path.remove(self)
        try:
            spec = importlib.util.find_spec(fullname)
        finally:
            sys.meta_path.insert(0, self)
        if spec is None or spec.loader is None:
            return None  # not importable: the import fails as it would without the hook
        loader = spec.loader
        exec_module = loader.exec_module

        def exec_and_patch(module):
            exec_module(module)
            PATCHES.pop(fullname)()

        loader.exec_module = exec_and_patch
        return spec


sys.meta_path.insert(0, _AfterImport())
