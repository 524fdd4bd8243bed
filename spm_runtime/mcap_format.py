"""The recording's file format (no ROS import): MCAP in rosbag2's ros2 profile.

Written by the runtime (recorder), read by the analysis (spm_analysis.runs): the metadata
record, the writer, and the rosbag2-format ``ros2msg`` schema text of each message type.

Schema text.

The format is rosbag2's "complete message definition" (ros2/rosbag2,
docs/message_definition_encoding.md; rosbag2_cpp LocalMessageDefinitionSource::get_full_text):
the root type's .msg text, then, depth first and each type once, for every dependency
(sorted by name, as rosbag2's std::set does) ``"\\n" + "=" * 80 + "\\n" + "MSG: pkg/Type\\n"``
followed by that type's .msg text. Dependency names are written as they appear in the field
declaration (``std_msgs/Header``), unqualified names get the parent's package.

Definitions are found by a resolver over search paths: ``$SPM_MSG_PATH`` (os.pathsep list of
share-like dirs holding ``<pkg>/msg/<Type>.msg``), each prefix of ``$AMENT_PREFIX_PATH``
(``<prefix>/share``), this interpreter's ``sys.prefix/share`` (the pip ROS wheels install
there), the repository's ``msgs/msg`` for ``spm_msgs``, and finally embedded copies of
``std_msgs/Header`` and ``builtin_interfaces/Time``.
"""

from __future__ import annotations

import functools
import logging
import os
import re
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import foxglove
from foxglove import Channel, Context, Schema
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from spm_runtime.live import LiveFeed
from spm_sim.paths import software_version

_LOG = logging.getLogger(__name__)

PROFILE = "ros2"
METADATA_NAME = "spm_aec"  # the run's metadata record
METADATA_KEYS = ("scenario_name", "scenario_yaml", "controller_kind", "parameters_yaml",
                 "software_version")
# recordings made before these existed lack them: run_overrides; message_layout and run_id
# (a file without message_layout has layout 1: no tag on the measurements, no run id on
# /grid/* and the controllers' status; its messages decode with the schemas it carries)
OPTIONAL_METADATA_KEYS = ("run_overrides", "message_layout", "run_id")
# the layout of spm_msgs this code writes: 2 = tagged measurements, run ids on every run topic;
# 3 = the simulator's status carries realtime's overruns and lag distribution
MESSAGE_LAYOUT = 3
CHUNK_BYTES = 1 << 20  # a writer killed mid-run loses at most the chunk being filled (the
# simulator's recording also what it holds for its next batch: spm_runtime.lockstep)
# A chunk is compressed in the write that fills it. Realtime runs write in a step's slack,
# where Zstd's 5-7 ms for 1 MB of a run's messages overran a 10 ms period; LZ4 takes 0.3 ms
# (and half the CPU) for a file 27 % larger (docs/performance.md, "Realtime")
COMPRESSIONS = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4}
REALTIME_COMPRESSION = "lz4"

DELIMITER = "=" * 80
PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)
_NAME = r"[A-Za-z][A-Za-z0-9_]*"
_TYPE_RE = re.compile(rf"^(?P<pkg>{_NAME})/(?:(?P<ns>{_NAME})/)?(?P<type>{_NAME})$")
# Declared field type at the start of a line: the type token, then array / bound suffixes.
_FIELD_RE = re.compile(r"^\s*(?P<type>[A-Za-z][A-Za-z0-9_/]*)(?:<=\d+)?(?:\[[^\]]*\])?\s+\S")

_REPO_MSGS = Path(__file__).resolve().parents[1] / "msgs" / "msg"

# Copies of the ROS 2 Kilted definitions (ros-std-msgs 5.5.1, ros-builtin-interfaces 2.3.0
# wheels, share/<pkg>/msg/*.msg), used only when no installed copy is found. Comments are
# part of the text rosbag2 records, so these are verbatim.
EMBEDDED_DEFINITIONS: dict[str, str] = {
    "std_msgs/msg/Header": (
        "# Standard metadata for higher-level stamped data types.\n"
        "# This is generally used to communicate timestamped data\n"
        "# in a particular coordinate frame.\n"
        "\n"
        "# Two-integer timestamp that is expressed as seconds and nanoseconds.\n"
        "builtin_interfaces/Time stamp\n"
        "\n"
        "# Transform frame with which this data is associated.\n"
        "string frame_id\n"
    ),
    "builtin_interfaces/msg/Time": (
        "# This message communicates ROS Time defined here:\n"
        "# https://design.ros2.org/articles/clock_and_time.html\n"
        "\n"
        "# The seconds component, valid over all int32 values.\n"
        "int32 sec\n"
        "\n"
        "# The nanoseconds component, valid in the range [0, 1e9).\n"
        "uint32 nanosec\n"
    ),
}


class SchemaError(LookupError):
    """A message definition could not be found or a type name is not understood."""


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``pkg/Type`` or ``pkg/msg/Type`` -> (pkg, namespace, Type)."""
    match = _TYPE_RE.match(type_name.strip())
    if match is None:
        raise SchemaError(f"message type name not understood: {type_name!r}")
    return match["pkg"], match["ns"] or "msg", match["type"]


def normalize_type_name(type_name: str) -> str:
    """Canonical ``pkg/msg/Type`` form."""
    pkg, ns, name = split_type_name(type_name)
    return f"{pkg}/{ns}/{name}"


def default_search_paths() -> list[Path]:
    """Share-like directories searched for ``<pkg>/<ns>/<Type>.msg``, in priority order."""
    paths: list[Path] = []
    for entry in os.environ.get("SPM_MSG_PATH", "").split(os.pathsep):
        if entry:
            paths.append(Path(entry))
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            paths.append(Path(prefix) / "share")
    paths.append(Path(sys.prefix) / "share")
    return paths


class MsgResolver:
    """Finds .msg texts by type name over search paths, with embedded fallbacks."""

    def __init__(
        self,
        search_paths: Sequence[Path] | None = None,
        extra_packages: dict[str, Path] | None = None,
        embedded: dict[str, str] | None = None,
    ) -> None:
        self.search_paths = list(default_search_paths() if search_paths is None else search_paths)
        # package -> directory of its .msg files, searched after the share dirs
        self.extra_packages = (
            {"spm_msgs": _REPO_MSGS} if extra_packages is None else dict(extra_packages)
        )
        self.embedded = EMBEDDED_DEFINITIONS if embedded is None else embedded
        self._cache: dict[str, str] = {}

    def candidates(self, type_name: str) -> Iterable[Path]:
        pkg, ns, name = split_type_name(type_name)
        for share in self.search_paths:
            yield share / pkg / ns / f"{name}.msg"
        if pkg in self.extra_packages and ns == "msg":
            yield self.extra_packages[pkg] / f"{name}.msg"

    def text(self, type_name: str) -> str:
        """The .msg text of a type, exactly as stored in its file."""
        key = normalize_type_name(type_name)
        if key in self._cache:
            return self._cache[key]
        for path in self.candidates(key):
            if path.is_file():
                self._cache[key] = path.read_text(encoding="utf-8")
                _LOG.debug("definition of %s from %s", key, path)
                return self._cache[key]
        if key in self.embedded:
            _LOG.debug("definition of %s from the embedded copy", key)
            self._cache[key] = self.embedded[key]
            return self._cache[key]
        raise SchemaError(
            f"no .msg definition for {key} in {[str(p) for p in self.candidates(key)]} "
            "(set SPM_MSG_PATH or AMENT_PREFIX_PATH)"
        )


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, sorted, as written (``pkg/Type``)."""
    deps: set[str] = set()
    for raw in text.splitlines():
        line = raw.split("#", 1)[0]
        match = _FIELD_RE.match(line)
        if match is None:
            continue
        field_type = match["type"]
        if field_type in PRIMITIVE_TYPES:
            continue
        if field_type == "Header":  # ROS 1 shorthand still accepted by rosidl
            field_type = "std_msgs/Header"
        deps.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(deps)


def ros2msg_schema(type_name: str, resolver: MsgResolver | None = None) -> str:
    """rosbag2 ``ros2msg`` schema text (root definition plus all dependencies) of a type."""
    resolver = resolver if resolver is not None else _default_resolver()
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise SchemaError(f"recursion too deep resolving {type_name}")
        text = resolver.text(name)
        result = text
        for dep in msg_dependencies(text, split_type_name(name)[0]):
            key = normalize_type_name(dep)
            if key in seen:
                continue
            seen.add(key)
            result += f"\n{DELIMITER}\nMSG: {dep}\n" + append(dep, depth - 1)
        return result

    return append(type_name, 50)


@functools.cache
def _default_resolver() -> MsgResolver:
    return MsgResolver()


def schema_name(type_name: str) -> str:
    """Schema record name rosbag2 writes: ``pkg/msg/Type``."""
    return normalize_type_name(type_name)


def run_metadata(scenario_name: str, scenario_source: str | Path, controller_kind: str,
                 parameters_file: str, run_overrides: str, run_id: str = "") -> dict[str, str]:
    """The run's metadata record (METADATA_NAME): what the analysis and replay need to know
    of the run besides its messages. run_overrides is JSON (t_end, mode, ...); run_id in hex
    (public: every message carries it), "" when the writer was not told it."""
    return {
        "message_layout": str(MESSAGE_LAYOUT),
        "run_id": run_id,
        "scenario_name": scenario_name,
        "scenario_yaml": Path(scenario_source).read_text(),
        "controller_kind": controller_kind,
        "parameters_yaml": Path(parameters_file).read_text() if parameters_file else "",
        "software_version": software_version(),
        "run_overrides": run_overrides,
    }


RunChannel = Channel  # a recording's channel handle (McapRunWriter.add_channel)


class McapRunWriter:
    """One MCAP file in the ros2 profile, written by Foxglove's SDK (foxglove-sdk: the Rust
    MCAP writer of the mcap project behind a Python call), because the lockstep records up to
    116 messages a step and mcap's Python writer costs several times more per message
    (docs/design.md, "Recording"). Chunks of CHUNK_BYTES, Zstd-compressed (realtime: LZ4,
    REALTIME_COMPRESSION); a writer killed mid-run leaves every complete chunk readable (the
    one being filled is cut short).
    Channels are registered when the recording starts; the file lists those that carried a
    message. With a live feed (spm_runtime.live), every batch written is offered to it too,
    while a client subscribes: the clients get the recording's bytes."""

    def __init__(self, path: Path, metadata: dict[str, str], live: LiveFeed | None = None,
                 compression: str = "zstd") -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._context = Context()  # this file's channels only (the SDK's default is global)
        options = MCAPWriteOptions(compression=COMPRESSIONS[compression], profile=PROFILE,
                                   chunk_size=CHUNK_BYTES)
        self._writer = foxglove.open_mcap(path, allow_overwrite=True, context=self._context,
                                          writer_options=options)
        self._writer.write_metadata(METADATA_NAME, metadata)
        self._schemas: dict[str, Schema] = {}
        self._closed = False
        self.messages = 0
        self.live = live

    def add_channel(self, topic: str, type_name: str) -> RunChannel:
        if type_name not in self._schemas:
            self._schemas[type_name] = Schema(name=schema_name(type_name), encoding="ros2msg",
                                              data=ros2msg_schema(type_name).encode())
        channel = Channel(topic, message_encoding="cdr", schema=self._schemas[type_name],
                          context=self._context)
        if self.live is not None:  # keyed by the object: the writer keeps its channels
            self.live.add_channel(id(channel), topic, self._schemas[type_name])
        return channel

    def write(self, channel: RunChannel, data: bytes, log_time_ns: int) -> None:
        # the SDK's channel without its Python wrapper (which checks for JSON and str on every
        # call, 0.6 µs); publish time = log time, sequence numbers per channel
        channel.base.log(data, log_time_ns)
        self.messages += 1
        if self.live is not None and self.live.active:
            self.live.offer((id(channel),), (data,), (log_time_ns,))

    def write_all(self, channels: Sequence[RunChannel], data: Sequence[bytes],
                  log_times_ns: Sequence[int]) -> None:
        """write() of each (channel, data, log time) of the three sequences, in order."""
        for channel, message, log_time_ns in zip(channels, data, log_times_ns, strict=True):
            channel.base.log(message, log_time_ns)
        self.messages += len(data)
        if self.live is not None and self.live.active:  # one look per batch when nobody is
            self.live.offer([id(c) for c in channels], data, log_times_ns)

    def attach(self, name: str, data: bytes, media_type: str = "text/csv") -> None:
        """A file kept with the recording (an MCAP attachment; readers of messages skip it)."""
        now = time.time_ns()
        self._writer.attach(log_time=now, create_time=now, name=name, media_type=media_type,
                            data=data)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._writer.close()
        if self.live is not None:
            self.live.close()
