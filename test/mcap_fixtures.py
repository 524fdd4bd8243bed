"""Test helpers: MCAP run files and trajectories written from synthetic arrays.

The same profile, encodings and schemas as the recorder (profile ros2, ros2msg schemas from
spm_runtime.mcap_format, CDR messages via mcap_ros2, log time = stamp), so that the analysis
can be tested on files whose content is known exactly.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mcap_ros2.writer import Writer
from rosbags.highlevel import AnyReader

from spm_runtime.mcap_format import METADATA_NAME, ros2msg_schema
from spm_sim import interface
from spm_sim.interface import MachineId
from spm_sim.trajectory import (
    BUS_FIELDS,
    MACHINE_FIELDS,
    CommandSeries,
    EventRecord,
    RunMetadata,
    Trajectory,
)

SNAPSHOT_TYPE, EVENT_TYPE = interface.SNAPSHOT_TYPE, interface.EVENT_TYPE
STATUS_TYPE, COMMAND_TYPE = interface.STATUS_TYPE, interface.COMMAND_TYPE


def _stamp_dict(t: float) -> dict[str, int]:
    sec, nanosec = interface.stamp_parts(t)
    return {"sec": sec, "nanosec": nanosec}


def _header(t: float, frame_id: str = "") -> dict[str, Any]:
    return {"stamp": _stamp_dict(t), "frame_id": frame_id}


def snapshot_message(run_arrays: Mapping[str, Any], k: int) -> dict[str, Any]:
    """Message dict (mcap_ros2 writer) of sample k of snapshot arrays shaped like a Run."""
    msg: dict[str, Any] = {
        "header": _header(float(run_arrays["t"][k])),
        "step": int(run_arrays["step"][k]) if "step" in run_arrays else k,
        "bus_numbers": [int(x) for x in run_arrays["bus_numbers"]],
        "machine_buses": [int(x) for x in run_arrays["machine_buses"]],
        "active_event": str(run_arrays.get("active_event", [""] * (k + 1))[k]),
    }
    for name in BUS_FIELDS + MACHINE_FIELDS:
        values = run_arrays.get(name)
        width = len(msg["bus_numbers"] if name in BUS_FIELDS else msg["machine_buses"])
        msg[name] = [0.0] * width if values is None else [float(v) for v in values[k]]
    return msg


def write_run(
    path: str | Path,
    arrays: Mapping[str, Any],
    events: Sequence[EventRecord] = (),
    metadata: Mapping[str, str] | None = None,
    commands: Mapping[int, CommandSeries] | None = None,
    final_state: int | None = 2,
    chunk_size: int = 1024 * 1024,
) -> Path:
    """Write snapshot arrays (Trajectory field names) as a rosbag2-style MCAP file.

    The same profile, encodings and schemas as the recorder (profile ros2, ros2msg schemas
    from spm_runtime.mcap_format, CDR messages, log time = stamp), the metadata record first
    as the recorder writes it; final_state None leaves the final status out.
    """
    path = Path(path)
    with path.open("wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size)
        if metadata is not None:
            # mcap_ros2's Writer has no metadata call; its inner mcap Writer does.
            writer._writer.add_metadata(METADATA_NAME, dict(metadata))
        schemas = {
            t: writer.register_msgdef(t, ros2msg_schema(t))
            for t in (SNAPSHOT_TYPE, EVENT_TYPE, STATUS_TYPE, COMMAND_TYPE)
        }
        for item in _messages(arrays, events, commands or {}, final_state):
            topic, typename, t, msg = item
            ns = interface.to_ns(t)
            writer.write_message(topic, schemas[typename], msg, log_time=ns, publish_time=ns)
        writer.finish()
    return path


def _messages(
    arrays: Mapping[str, Any],
    events: Sequence[EventRecord],
    commands: Mapping[int, CommandSeries],
    final_state: int | None,
) -> Iterator[tuple[str, str, float, dict[str, Any]]]:
    items: list[tuple[float, int, str, str, dict[str, Any]]] = []
    for k in range(len(arrays["t"])):
        t = float(arrays["t"][k])
        items.append((t, 1, interface.SNAPSHOT, SNAPSHOT_TYPE, snapshot_message(arrays, k)))
    for e in events:
        msg = {
            "header": _header(e.t), "kind": e.kind, "bus": e.bus, "from_bus": e.from_bus,
            "to_bus": e.to_bus, "value": e.value, "description": e.description,
        }
        items.append((e.t, 0, interface.EVENTS, EVENT_TYPE, msg))
    for j, c in commands.items():
        for k in range(len(c.t)):
            msg = {
                "header": _header(float(c.t[k])), "machine_index": j, "step": int(c.step[k]),
                "u": float(c.u[k]), "controller_kind": c.controller_kind,
                "controller_id": MachineId(j).controller_node, "status": int(c.status[k]),
                "rejected_inputs": 0,
            }
            items.append((float(c.t[k]), 2, MachineId(j).command_topic, COMMAND_TYPE, msg))
    if final_state is not None:
        t_end = float(arrays["t"][-1])
        msg = {
            "header": _header(t_end), "state": final_state, "step": len(arrays["t"]) - 1,
            "machines_total": len(arrays["machine_buses"]),
            "machines_ready": len(arrays["machine_buses"]), "missed_deadlines": 0,
            "missed_now": [], "rejected_now": [], "step_wall_ms": 0.0,
            "real_time_factor": math.nan, "message": interface.STATE_NAMES.get(final_state, ""),
        }
        items.append((t_end, 3, interface.STATUS, STATUS_TYPE, msg))
    items.sort(key=lambda x: (x[0], x[1]))
    for t, _, topic, typename, msg in items:
        yield topic, typename, t, msg


def trajectory_from_arrays(
    arrays: Mapping[str, Any],
    events: Sequence[EventRecord] = (),
    metadata: RunMetadata | None = None,
    path: str | Path = "<memory>",
) -> Trajectory:
    """A Trajectory from in-memory arrays (its field names).

    Missing per-machine / per-bus arrays are filled with NaN.
    """
    t = np.asarray(arrays["t"], dtype=float)
    bus_numbers = np.asarray(arrays["bus_numbers"], dtype=np.int64)
    machine_buses = np.asarray(arrays["machine_buses"], dtype=np.int64)
    shapes = {name: (len(t), len(bus_numbers)) for name in BUS_FIELDS}
    shapes.update({name: (len(t), len(machine_buses)) for name in MACHINE_FIELDS})
    filled = {
        name: (np.asarray(arrays[name], dtype=float).reshape(shape) if name in arrays
               else np.full(shape, np.nan))
        for name, shape in shapes.items()
    }
    return Trajectory(
        path=Path(path),
        t=t,
        step=np.asarray(arrays.get("step", np.arange(len(t))), dtype=np.int64),
        bus_numbers=bus_numbers,
        machine_buses=machine_buses,
        active_event=[str(x) for x in arrays.get("active_event", [""] * len(t))],
        events=sorted(events, key=lambda e: e.t),
        metadata=metadata or RunMetadata(),
        **filled,
    )


def read_topic(path: Path, topic: str) -> list:
    """A recorded topic's messages, decoded by an independent reader (rosbags)."""
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
