"""rosbag2-format ``ros2msg`` schema text for a message type (no ROS import).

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
import struct
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

_LOG = logging.getLogger(__name__)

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

_REPO_MSGS = Path(__file__).resolve().parents[2] / "msgs" / "msg"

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


# ----------------------------------------------------------------------------- CDR decoding
# A small decoder compiled from a ros2msg schema: plain CDR (XCDR1, what ROS 2 DDS uses),
# primitive arrays as numpy arrays in one call instead of one Python call per element.
_PRIMITIVE_DTYPES: dict[str, str] = {
    "bool": "u1", "byte": "u1", "char": "u1", "uint8": "u1", "int8": "i1",
    "int16": "i2", "uint16": "u2", "int32": "i4", "uint32": "u4",
    "int64": "i8", "uint64": "u8", "float32": "f4", "float64": "f8",
}
_FIELD_DECL_RE = re.compile(
    r"^\s*(?P<type>[A-Za-z][A-Za-z0-9_/]*)(?P<bound><=\d+)?(?P<array>\[(?P<size><=)?(?P<n>\d*)\])?"
    r"\s+(?P<name>[A-Za-z][A-Za-z0-9_]*)\s*(?P<rest>.*)$"
)


@dataclass(frozen=True)
class MsgField:
    name: str
    type: str  # primitive name, "string", or pkg/msg/Type
    array: int | None  # None scalar, -1 sequence (bounded or not), N fixed-size array


def split_schema(schema_text: str, root_type: str) -> dict[str, str]:
    """rosbag2 ros2msg schema text -> {pkg/msg/Type: its .msg text}."""
    sections = re.split(rf"^{DELIMITER}\s*$", schema_text, flags=re.MULTILINE)
    texts = {normalize_type_name(root_type): sections[0]}
    for section in sections[1:]:
        body = section.lstrip("\n")
        head, _, rest = body.partition("\n")
        if not head.startswith("MSG: "):
            raise SchemaError(f"schema section does not start with 'MSG: ': {head[:60]!r}")
        texts[normalize_type_name(head[5:].strip())] = rest
    return texts


def parse_fields(text: str, package: str) -> list[MsgField]:
    """Fields of a .msg text in order (constants and comments skipped)."""
    fields: list[MsgField] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        match = _FIELD_DECL_RE.match(line)
        if match is None:
            raise SchemaError(f"cannot parse .msg line {raw!r}")
        if match["rest"].startswith("="):
            continue  # a constant, not on the wire
        base = match["type"]
        if base in ("wstring",):
            raise SchemaError(f"{base} fields are not supported")
        if base not in _PRIMITIVE_DTYPES and base != "string":
            base = "std_msgs/msg/Header" if base == "Header" else normalize_type_name(
                base if "/" in base else f"{package}/{base}")
        array = None
        if match["array"]:
            array = -1 if (match["size"] or not match["n"]) else int(match["n"])
        fields.append(MsgField(match["name"], base, array))
    return fields


class _Cursor:
    __slots__ = ("buf", "pos")

    def __init__(self, buf: bytes) -> None:
        self.buf = buf
        self.pos = 4  # after the encapsulation header; alignment counts from here

    def align(self, size: int) -> None:
        rem = (self.pos - 4) % size
        if rem:
            self.pos += size - rem


_STRUCT_CODES = {"u1": "B", "i1": "b", "i2": "h", "u2": "H", "i4": "i", "u4": "I",
                 "i8": "q", "u8": "Q", "f4": "f", "f8": "d"}  # struct's standard sizes


def _scalar_reader(dtype: np.dtype) -> Callable[[_Cursor], Any]:
    size = dtype.itemsize
    big = dtype.byteorder == ">" or (dtype.byteorder == "=" and sys.byteorder == "big")
    code = _STRUCT_CODES[f"{dtype.kind}{size}"]
    unpack = struct.Struct((">" if big else "<") + code).unpack_from

    def read(cur: _Cursor) -> Any:
        if size > 1:
            cur.align(size)
        value = unpack(cur.buf, cur.pos)[0]
        cur.pos += size
        return value

    return read


def _array_reader(dtype: np.dtype, count: int | None, uint32: Callable) -> Callable:
    size = dtype.itemsize

    def read(cur: _Cursor) -> np.ndarray:
        n = uint32(cur) if count is None else count
        if n == 0:
            return np.empty(0, dtype=dtype.newbyteorder("="))
        if size > 1:
            cur.align(size)
        end = cur.pos + n * size
        if end > len(cur.buf):
            raise ValueError(f"array of {n} elements runs past the end of the message")
        arr = np.frombuffer(cur.buf, dtype=dtype, count=n, offset=cur.pos)
        cur.pos = end
        return arr.astype(dtype.newbyteorder("="), copy=True)

    return read


def _string_reader(uint32: Callable) -> Callable[[_Cursor], str]:
    def read(cur: _Cursor) -> str:
        n = uint32(cur)
        start = cur.pos
        cur.pos += n
        if cur.pos > len(cur.buf):
            raise ValueError("string runs past the end of the message")
        # n counts the terminating NUL; some serializers write 0 for ""
        return cur.buf[start : start + max(n - 1, 0)].decode("utf-8")

    return read


def cdr_decoder(type_name: str, schema_text: str) -> Callable[[bytes], Any]:
    """Compile a decoder bytes -> message (SimpleNamespace; primitive arrays as numpy)."""
    texts = split_schema(schema_text, type_name)
    readers: dict[tuple[str, bool], Callable[[_Cursor], Any]] = {}

    def reader_for(typ: str, little: bool) -> Callable[[_Cursor], Any]:
        key = (typ, little)
        if key in readers:
            return readers[key]
        if typ not in texts:
            raise SchemaError(f"schema of {type_name} lacks the definition of {typ}")
        order = "<" if little else ">"
        uint32 = _scalar_reader(np.dtype(order + "u4"))
        parts: list[tuple[str, Callable[[_Cursor], Any]]] = []
        for f in parse_fields(texts[typ], split_type_name(typ)[0]):
            parts.append((f.name, _field_reader(f, order, uint32, little)))

        def read(cur: _Cursor) -> SimpleNamespace:
            return SimpleNamespace(**{name: part(cur) for name, part in parts})

        readers[key] = read
        return read

    def _field_reader(f: MsgField, order: str, uint32: Callable, little: bool) -> Callable:
        if f.type in _PRIMITIVE_DTYPES:
            dtype = np.dtype(order + _PRIMITIVE_DTYPES[f.type])
            if f.array is None:
                scalar = _scalar_reader(dtype)
                return (lambda cur: bool(scalar(cur))) if f.type == "bool" else scalar
            array = _array_reader(dtype, None if f.array < 0 else f.array, uint32)
            return (lambda cur: array(cur).astype(bool)) if f.type == "bool" else array
        one = _string_reader(uint32) if f.type == "string" else reader_for(f.type, little)
        if f.array is None:
            return one
        count = f.array

        def read_many(cur: _Cursor) -> list[Any]:
            n = uint32(cur) if count < 0 else count
            return [one(cur) for _ in range(n)]

        return read_many

    root = normalize_type_name(type_name)

    def decode(data: bytes) -> Any:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise ValueError("invalid or unsupported CDR encapsulation header")
        return reader_for(root, bool(data[1]))(_Cursor(data))

    reader_for(root, True)  # compile now: schema errors surface here, not per message
    return decode
