"""One recorded run (MCAP, rosbag2's ros2 profile) read into a Trajectory (no ROS import).

Inputs: /grid/snapshot (spm_msgs/SystemSnapshot, required), /grid/events
(spm_msgs/ScenarioEvent), /grid/status (spm_msgs/SimulatorStatus), /machine_NN/command
(spm_msgs/ExcitationCommand, optional) and the metadata record ``spm_aec``
(spm_runtime.mcap_format). A file cut short still gives every sample before the cut: the
trajectory comes back with ``complete = False`` and a warning (``allow_incomplete=False``
refuses it instead). Topic names, types and state codes: spm_sim.interface.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from spm_analysis.mcap_reader import DECODERS, RawRun, RunFileError, decode_topic, scan
from spm_runtime.mcap_format import METADATA_KEYS, METADATA_NAME, OPTIONAL_METADATA_KEYS
from spm_sim import interface
from spm_sim.trajectory import (
    BUS_FIELDS,
    MACHINE_FIELDS,
    CommandSeries,
    EventRecord,
    RunMetadata,
    Trajectory,
)

_LOG = logging.getLogger(__name__)


class RunMismatchError(ValueError):
    """Runs that should share a scenario (one comparison) do not."""


def _stamp(header: Any) -> float:
    return interface.stamp_seconds(header.stamp.sec, header.stamp.nanosec)


def _field(msg: Any, name: str) -> Any:
    return msg[name] if isinstance(msg, Mapping) else getattr(msg, name)


def _snapshot_arrays(msgs: list[Any], path: Path) -> dict[str, Any]:
    steps = np.array([int(_field(m, "step")) for m in msgs], dtype=np.int64)
    order = np.argsort(steps, kind="stable")
    # A repeated step (re-published sample) keeps its last copy.
    keep = np.ones(len(order), dtype=bool)
    keep[:-1] = steps[order][1:] != steps[order][:-1]
    msgs = [msgs[i] for i in order[keep]]
    first = msgs[0]
    bus_numbers = np.asarray(_field(first, "bus_numbers"), dtype=np.int64)
    machine_buses = np.asarray(_field(first, "machine_buses"), dtype=np.int64)
    b, m = len(bus_numbers), len(machine_buses)
    out: dict[str, Any] = {
        "t": np.array([_stamp(_field(x, "header")) for x in msgs]),
        "step": np.array([int(_field(x, "step")) for x in msgs], dtype=np.int64),
        "bus_numbers": bus_numbers,
        "machine_buses": machine_buses,
        "active_event": [str(_field(x, "active_event")) for x in msgs],
        "n_duplicates": int((~keep).sum()),
    }
    for names, size in ((BUS_FIELDS, b), (MACHINE_FIELDS, m)):
        for name in names:
            rows = [np.asarray(_field(x, name), dtype=float) for x in msgs]
            bad = [k for k, r in enumerate(rows) if r.shape != (size,)]
            if bad:
                raise RunFileError(
                    path,
                    f"snapshot step {out['step'][bad[0]]}: {name} has {rows[bad[0]].size} "
                    f"values, expected {size}",
                )
            out[name] = np.vstack(rows) if rows else np.empty((0, size))
    return out


def _events(msgs: Iterable[Any]) -> list[EventRecord]:
    events = [
        EventRecord(
            t=_stamp(_field(x, "header")),
            kind=str(_field(x, "kind")),
            bus=int(_field(x, "bus")),
            from_bus=int(_field(x, "from_bus")),
            to_bus=int(_field(x, "to_bus")),
            value=float(_field(x, "value")),
            description=str(_field(x, "description")),
        )
        for x in msgs
    ]
    # An event re-published (e.g. for a late subscriber) is one event.
    unique = {(e.t, e.kind, e.bus, e.from_bus, e.to_bus): e for e in events}
    return sorted(unique.values(), key=lambda e: e.t)


def _without_runtime_reports(events: list[EventRecord], warn: Callable[[str], None]
                             ) -> list[EventRecord]:
    """The scenario's events; the reports on the same topic (the simulator's refused commands
    and clamped inputs, the controllers' refused samples) are not part of the event timeline,
    and are said as warnings."""
    reports = [e for e in events if e.kind in interface.RUNTIME_EVENT_KINDS]
    for kind in interface.RUNTIME_EVENT_KINDS:
        mine = [e for e in reports if e.kind == kind]
        if mine:
            warn(f"{len(mine)} {kind} report(s) of the run, first at t = {mine[0].t:g} s:"
                 f" {mine[0].description}")
    return [e for e in events if e.kind not in interface.RUNTIME_EVENT_KINDS]


def _commands(msgs: list[Any], machine_index: int) -> CommandSeries:
    msgs = sorted(msgs, key=lambda x: int(_field(x, "step")))
    kinds = {str(_field(x, "controller_kind")) for x in msgs}
    return CommandSeries(
        machine_index=machine_index,
        t=np.array([_stamp(_field(x, "header")) for x in msgs]),
        step=np.array([int(_field(x, "step")) for x in msgs], dtype=np.int64),
        u=np.array([float(_field(x, "u")) for x in msgs]),
        status=np.array([int(_field(x, "status")) for x in msgs], dtype=np.int64),
        controller_kind=kinds.pop() if len(kinds) == 1 else ",".join(sorted(kinds)),
    )


def _metadata(raw: RawRun, warn: Callable[[str], None]) -> RunMetadata:
    record = raw.metadata.get(METADATA_NAME)
    if record is None:
        warn(f"no '{METADATA_NAME}' metadata record: scenario and controller unknown")
        return RunMetadata()
    missing = [k for k in METADATA_KEYS if k not in record]
    if missing:
        warn(f"metadata record '{METADATA_NAME}' lacks {missing}")
    return RunMetadata(present=True, **{k: str(record.get(k, ""))
                                        for k in METADATA_KEYS + OPTIONAL_METADATA_KEYS})


def read_run(
    path: str | Path,
    *,
    commands: bool = False,
    allow_incomplete: bool = True,
    require_finished: bool = False,
    decoder: str = "numpy",
) -> Trajectory:
    """Read one MCAP run. Raises RunFileError for files that cannot be analysed, for a file
    cut short unless allow_incomplete, and for a run that did not end by itself (interrupted,
    final status missing) when require_finished."""
    path = Path(path)
    if not path.is_file():
        raise RunFileError(path, "no such file")
    if decoder not in DECODERS:
        raise ValueError(f"decoder must be one of {sorted(DECODERS)}, got {decoder!r}")
    warnings: list[str] = []

    def warn(text: str) -> None:
        warnings.append(text)
        _LOG.warning("%s: %s", path, text)

    def wanted(topic: str) -> bool:
        if topic in (interface.SNAPSHOT, interface.EVENTS, interface.STATUS):
            return True
        machine_topic = interface.machine_topic(topic)
        return commands and machine_topic is not None and machine_topic[1] == "command"

    raw = scan(path, wanted)
    if not raw.complete:
        if not allow_incomplete:
            raise RunFileError(path, f"incomplete recording: {raw.problem}")
        warn(f"incomplete recording, analysing what was read: {raw.problem}")
    if raw.profile and raw.profile != "ros2":
        warn(f"MCAP profile is {raw.profile!r}, expected 'ros2'")
    dec = DECODERS[decoder]()
    snapshots = decode_topic(raw, interface.SNAPSHOT, interface.SNAPSHOT_TYPE, dec, path)
    if not snapshots:
        present = sorted({tp for tp, _ in raw.channels.values()})
        raise RunFileError(
            path, f"no {interface.SNAPSHOT} messages (topics in the file: {present or 'none'})"
        )
    arrays = _snapshot_arrays(snapshots, path)
    if arrays.pop("n_duplicates"):
        warn("repeated snapshot steps: the last copy of each was kept")
    if len(arrays["t"]) < 2:
        raise RunFileError(path, "fewer than 2 snapshots: nothing to analyse")
    events = _events(decode_topic(raw, interface.EVENTS, interface.EVENT_TYPE, dec, path))
    events = _without_runtime_reports(events, warn)
    if not events:
        warn(f"no {interface.EVENTS} messages: indices are taken from the first sample")
    _check_coverage(arrays["step"], arrays["t"], events, warn)
    run = Trajectory(path=path, events=events, metadata=_metadata(raw, warn),
                     warnings=warnings, complete=raw.complete, **arrays)
    _read_status(run, decode_topic(raw, interface.STATUS, interface.STATUS_TYPE, dec, path))
    if not run.finished:
        problem = (f"the run did not end: last simulator state {run.final_state or 'unknown'!r}"
                   f" at t = {run.t[-1]:g} s (interrupted, or its final status not recorded)")
        if require_finished:
            raise RunFileError(path, problem)
        warn(problem)
    if commands:
        for topic in sorted(raw.messages):
            machine_topic = interface.machine_topic(topic)
            if machine_topic is not None and machine_topic[1] == "command":
                j = int(machine_topic[0])
                run.commands[j] = _commands(
                    decode_topic(raw, topic, interface.COMMAND_TYPE, dec, path), j)
    _check_finite(run, warn)
    return run


def _check_coverage(
    steps: np.ndarray, t: np.ndarray, events: Sequence[EventRecord], warn: Callable[[str], None]
) -> None:
    """The first sample is the reference: say so when it is not the initial equilibrium."""
    if steps[0] != 0:
        warn(f"recording starts at step {steps[0]} (t = {t[0]:g} s), not 0: the reference "
             "(first sample) may not be the pre-disturbance equilibrium")
    if events and events[0].t < t[0]:
        warn(f"first event (t = {events[0].t:g} s) precedes the first snapshot "
             f"(t = {t[0]:g} s): references are post-disturbance values")
    missing = int(steps[-1] - steps[0] + 1 - len(steps))
    if missing:
        warn(f"{missing} snapshot steps missing between {steps[0]} and {steps[-1]}")


def _read_status(run: Trajectory, msgs: list[Any]) -> None:
    if not msgs:
        return
    # The last terminal state (done / diverged / error) if any, else the last status sent.
    terminal = [x for x in msgs if int(_field(x, "state")) in interface.TERMINAL_STATES]
    last = terminal[-1] if terminal else msgs[-1]
    run.final_state = interface.STATE_NAMES.get(int(_field(last, "state")), "unknown")
    run.final_message = str(_field(last, "message"))
    run.missed_deadlines = int(_field(last, "missed_deadlines"))
    if run.final_state == "diverged":
        run.diverged = {"t": _stamp(_field(last, "header")), "machines": [],
                        "reason": run.final_message}
    if run.final_state in ("diverged", "error"):
        msg = f"simulator ended in state {run.final_state!r}: {run.final_message}"
        run.warnings.append(msg)
        _LOG.warning("%s: %s", run.path, msg)


def _check_finite(run: Trajectory, warn: Callable[[str], None]) -> None:
    for name in ("bus_v", "omega", "q_e", "e_fd"):
        values = getattr(run, name)
        if not np.isfinite(values).all():
            k = int(np.argmax(~np.isfinite(values).all(axis=1)))
            warn(f"{name} has non-finite values from t = {run.t[k]:.4g} s")


def _scenario_key(run: Trajectory) -> tuple[str, str]:
    """What must agree between runs of one comparison: the scenario without its controllers."""
    text = run.metadata.scenario_yaml
    if not text:
        return run.metadata.scenario_name, ""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        return run.metadata.scenario_name, text
    if isinstance(doc, dict):
        doc = {k: v for k, v in doc.items() if k != "controllers"}
    return run.metadata.scenario_name, yaml.safe_dump(doc, sort_keys=True)


def _event_signature(run: Trajectory) -> list[tuple[float, str, int, int, int]]:
    return [(round(e.t, 6), e.kind, e.bus, e.from_bus, e.to_bus) for e in run.events]


def check_same_scenario(runs: Sequence[Trajectory]) -> None:
    """Raise RunMismatchError unless all runs are of one scenario (controllers may differ)."""
    if len(runs) < 2:
        return
    ref = runs[0]
    for run in runs[1:]:
        problems = []
        key_ref, key = _scenario_key(ref), _scenario_key(run)
        if key_ref[0] and key[0] and key_ref[0] != key[0]:
            problems.append(f"scenario {key[0]!r} vs {key_ref[0]!r}")
        elif key_ref[1] and key[1] and key_ref[1] != key[1]:
            problems.append("scenario YAML differs (beyond the controllers)")
        if run.n_buses != ref.n_buses or run.n_machines != ref.n_machines:
            problems.append(
                f"{run.n_buses} buses/{run.n_machines} machines vs "
                f"{ref.n_buses}/{ref.n_machines}"
            )
        if _event_signature(run) != _event_signature(ref):
            problems.append("different event sequences")
        if problems:
            raise RunMismatchError(
                f"{run.path} and {ref.path} are not runs of one scenario: " + "; ".join(problems)
            )
