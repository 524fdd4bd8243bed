#!/usr/bin/env python3
"""Benchmark of the recording's MCAP writer: CPU per message of the project's writer
(spm_runtime.mcap_format.McapRunWriter, Foxglove's SDK) against mcap's Python writer (the
previous design), on the lockstep's traffic: 110 channels (54 measurements, 54 commands, the
snapshot and the simulator's status), messages of the recorded sizes, zstd chunks of the same
size.

Interleaved repetitions; per writer the median thread CPU per message of the writing thread
and of the whole process (compression threads included), and the file size. Both files are
read back with mcap's reader and must hold the same messages (topic, log time, bytes).

    .venv/bin/python scripts/bench_mcap_writer.py [--steps 2000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from spm_runtime.mcap_format import CHUNK_BYTES, PROFILE, McapRunWriter

# payloads as recorded (CDR, with the header): measurement, command (with its auth tag),
# snapshot, /grid/status
MEASUREMENT_BYTES, COMMAND_BYTES, SNAPSHOT_BYTES, STATUS_BYTES = 116, 140, 6145, 105
N_MACHINES = 54


def traffic(steps: int) -> list[tuple[int, bytes, int]]:
    """(channel index, payload, log time ns) per message, a lockstep run's order. A payload
    is a fixed image of its size with 16 bytes that change each step (the measured values'
    low bits), so that it compresses about as the recorded ones do."""
    out = []

    def payload(size: int) -> bytes:
        return os.urandom(16) + (bytes(range(256)) * (size // 256 + 1))[:size - 16]
    for step in range(steps):
        t = 1_000_000_000 + step * 10_000_000
        for j in range(N_MACHINES):
            out.append((j, payload(MEASUREMENT_BYTES), t + j))
        for j in range(N_MACHINES):
            out.append((N_MACHINES + j, payload(COMMAND_BYTES), t + 100_000 + j))
        out.append((2 * N_MACHINES, payload(SNAPSHOT_BYTES), t + 200_000))
        out.append((2 * N_MACHINES + 1, payload(STATUS_BYTES), t + 200_001))
    return out


def topics() -> list[str]:
    return ([f"/machine_{j + 1}/measurement" for j in range(N_MACHINES)]
            + [f"/machine_{j + 1}/excitation_command" for j in range(N_MACHINES)]
            + ["/grid/snapshot", "/grid/status"])


def write_mcap_python(path: Path, messages) -> None:
    with path.open("wb") as fh:
        writer = Writer(fh, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="bench")
        schema = writer.register_schema(name="bench/msg/Bytes", encoding="ros2msg",
                                        data=b"uint8[] data")
        channels = [writer.register_channel(topic=t, message_encoding="cdr", schema_id=schema)
                    for t in topics()]
        for sequence, (c, data, t) in enumerate(messages):
            writer.add_message(channel_id=channels[c], log_time=t, data=data, publish_time=t,
                               sequence=sequence)
        writer.finish()


def write_run_writer(path: Path, messages) -> None:
    writer = McapRunWriter(path, {"bench": "1"})
    channels = [writer.add_channel(t, "std_msgs/msg/Header") for t in topics()]
    for c, data, t in messages:
        writer.write(channels[c], data, t)
    writer.close()


WRITERS = {"mcap Python writer (previous)": write_mcap_python,
           "McapRunWriter (foxglove-sdk)": write_run_writer}


def read_back(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as fh:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    messages = traffic(args.steps)
    figures: dict[str, list[tuple[float, float, int]]] = {name: [] for name in WRITERS}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeat):
            order = list(WRITERS.items())
            for name, write in order[rep % 2:] + order[:rep % 2]:
                path = Path(tmp) / f"{len(figures[name])}-{name[:4]}.mcap"
                thread0, process0 = time.thread_time(), time.process_time()
                write(path, messages)
                figures[name].append(((time.thread_time() - thread0) / len(messages) * 1e6,
                                      (time.process_time() - process0) / len(messages) * 1e6,
                                      path.stat().st_size))
        first, second = (read_back(p) for p in sorted(Path(tmp).glob("0-*.mcap")))
        if sorted(first) != sorted(second) or len(first) != len(messages):
            raise SystemExit("the two writers' files do not hold the same messages")
    print(f"{len(messages)} messages ({args.steps} steps of {len(messages) // args.steps}), "
          f"{args.repeat} interleaved repetitions, medians; both files read back equal")
    print(f"{'writer':<32} {'thread µs/msg':>13} {'process µs/msg':>14} {'file MB':>8} "
          f"{'ms per step':>11}")
    for name, rows in figures.items():
        thread = statistics.median(r[0] for r in rows)
        process = statistics.median(r[1] for r in rows)
        size = statistics.median(r[2] for r in rows) / 1e6
        print(f"{name:<32} {thread:>13.2f} {process:>14.2f} {size:>8.2f} "
              f"{process * len(messages) / args.steps / 1e3:>11.2f}")


if __name__ == "__main__":
    main()
