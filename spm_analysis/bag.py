"""``spm_aec bag``: tools for recorded MCAP files (no ROS import).

    spm_aec bag recover IN.mcap OUT.mcap   a file cut short (a recorder that was killed: no
                                           summary, no footer) rewritten as a complete one
    spm_aec bag info RUN.mcap              what a file holds and whether it is complete

``recover`` does what ``ros2 bag reindex`` and ``mcap recover`` do: every record up to the cut
(chunks CRC-checked, the last, partly written chunk dropped) is copied into a new file with
its own index, summary and footer, so that seeking readers (mcap's, rosbags') open it.
Schemas, channels, messages (with their log/publish times and sequence numbers), metadata and
attachments are kept as they are; the profile and library of the header too.
Exit status: 0 done, 1 nothing recoverable, 2 bad input.
"""

from __future__ import annotations

import argparse
import logging
import struct
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from spm_analysis.mcap_reader import RunFileError, scan
from spm_runtime.mcap_format import CHUNK_BYTES, METADATA_NAME
from spm_sim import interface
from spm_sim.trajectory import RunMetadata

LOG = logging.getLogger("spm_aec.bag")


@dataclass
class Recovery:
    """What a recovery copied, and why the input stopped where it did."""

    messages: Counter = field(default_factory=Counter)  # topic -> messages copied
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    last_log_time_ns: int | None = None
    input_complete: bool = False  # the input had its footer (nothing was missing)
    stopped_by: str = ""

    @property
    def total(self) -> int:
        return sum(self.messages.values())


def recover(source: Path, target: Path) -> Recovery:
    """Copy every readable record of source into a complete MCAP file at target."""
    if source.resolve() == target.resolve():
        raise ValueError("recover writes a new file: OUT must differ from IN")
    with source.open("rb") as stream, target.open("wb") as out:
        copier = _Copier(Writer(out, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD))
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                copier.copy(record)
        except (McapError, EOFError, ValueError, OSError, struct.error) as exc:
            copier.result.stopped_by = str(exc) or type(exc).__name__
        if not copier.started:
            raise ValueError(f"{source}: not an MCAP file ({copier.result.stopped_by})")
        copier.writer.finish()
    return copier.result


class _Copier:
    """Records of the input into the writer, ids renumbered as the writer assigns them."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.result = Recovery()
        self.started = False
        self.schema_ids: dict[int, int] = {}
        self.channels: dict[int, tuple[int, str]] = {}  # input id -> (output id, topic)

    def copy(self, record: object) -> None:
        w, result = self.writer, self.result
        if isinstance(record, Header):
            w.start(profile=record.profile, library=record.library)
            self.started = True
        elif not self.started:
            raise McapError("no header record")
        elif isinstance(record, Schema) and record.id not in self.schema_ids:
            self.schema_ids[record.id] = w.register_schema(record.name, record.encoding,
                                                           record.data)
            result.schemas += 1
        elif isinstance(record, Channel) and record.id not in self.channels:
            out_id = w.register_channel(record.topic, record.message_encoding,
                                        self.schema_ids.get(record.schema_id, 0),
                                        dict(record.metadata))
            self.channels[record.id] = (out_id, record.topic)
            result.channels += 1
            result.messages.setdefault(record.topic, 0)
        elif isinstance(record, Message) and record.channel_id in self.channels:
            out_id, topic = self.channels[record.channel_id]
            w.add_message(out_id, record.log_time, record.data, record.publish_time,
                          record.sequence)
            result.messages[topic] += 1
            result.last_log_time_ns = max(result.last_log_time_ns or 0, record.log_time)
        elif isinstance(record, Metadata):
            w.add_metadata(record.name, dict(record.metadata))
            result.metadata += 1
        elif isinstance(record, Attachment):
            w.add_attachment(record.create_time, record.log_time, record.name,
                             record.media_type, record.data)
            result.attachments += 1
        elif isinstance(record, Footer):
            result.input_complete = True
        # indexes, statistics, summary offsets, data end: the writer makes its own; a message
        # whose channel record was lost is unusable


def info(path: Path) -> str:
    """A few lines on what a file holds and whether it is complete."""
    raw = scan(path, lambda topic: True)
    counts = {topic: len(msgs) for topic, msgs in sorted(raw.messages.items())}
    lines = [f"{path}: profile {raw.profile!r}, {sum(counts.values())} messages on "
             f"{len(counts)} topics, metadata {sorted(raw.metadata)}",
             "complete (summary and footer)" if raw.complete
             else f"INCOMPLETE: {raw.problem} (spm_aec bag recover IN OUT completes it)"]
    record = raw.metadata.get(METADATA_NAME)
    if record is not None:  # which spm_msgs layout (spm_runtime.mcap_format.MESSAGE_LAYOUT)
        layout = RunMetadata(message_layout=str(record.get("message_layout", ""))).layout
        run_id = record.get("run_id") or "not recorded"
        lines.append(f"message layout {layout}, run id {run_id}")
    lines += [f"  {n:>8}  {topic}" for topic, n in counts.items()]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spm_aec bag", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="verb", required=True)
    rec = sub.add_parser("recover", help="rewrite a file cut short as a complete one")
    rec.add_argument("input", type=Path)
    rec.add_argument("output", type=Path)
    rec.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    inf = sub.add_parser("info", help="what a file holds, whether it is complete")
    inf.add_argument("run", type=Path)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="[bag] %(message)s")
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        if args.verb == "info":
            sys.stdout.write(info(args.run) + "\n")
            return 0
        if not args.input.is_file():
            raise ValueError(f"{args.input}: no such file")
        if args.output.exists() and not args.force:
            raise ValueError(f"{args.output} exists (--force to overwrite)")
        result = recover(args.input, args.output)
    except (ValueError, RunFileError) as exc:
        LOG.error("%s", exc)
        return 2
    if result.input_complete:
        LOG.info("%s was complete already; copied as it was", args.input)
    else:
        LOG.info("%s stopped at: %s", args.input, result.stopped_by or "end of file")
    t_last = ("-" if result.last_log_time_ns is None
              else f"{result.last_log_time_ns / interface.NS_PER_S:.3f}")
    LOG.info("wrote %s: %d messages on %d channels (last log time %s s), %d metadata, "
             "%d attachments", args.output, result.total, result.channels, t_last,
             result.metadata, result.attachments)
    return 0 if result.total else 1
