"""CDR codecs compiled from the .msg definitions (no ROS import).

Plain CDR (XCDR1, what ROS 2 DDS puts on the wire and rosbag2 records), two ways:

- :func:`cdr_decoder`: any message, compiled from a rosbag2 ``ros2msg`` schema
  (spm_runtime.mcap_format); primitive arrays as numpy arrays in one call instead of one
  Python call per element. The analysis reads recordings with it.
- :class:`FixedLayout`: the lockstep's hot path. A message whose variable-length parts
  (strings, sequences) keep the same value from one sample to the next (a machine's
  ``frame_id``, a controller's name) has a fixed byte layout: the image is built once, a
  sample is the image with its changing scalars packed in (``struct.pack_into`` at offsets
  computed here from the definition), and reading one back is one ``unpack_from`` after a
  check of the constant bytes. Offsets are never written by hand, so a field added to a
  .msg file moves them by itself.
- :func:`compile_encoder`: any message whose arrays change from one sample to the next
  (the grid's snapshot, the statuses), encoded whole from {field path: value}.

Longer than 500 lines because the three codecs share one reading of the .msg definitions
(field parser, CDR alignment, struct codes); apart, each would carry a copy of it.
"""

from __future__ import annotations

import operator
import re
import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from spm_runtime.mcap_format import (
    DELIMITER,
    MsgResolver,
    SchemaError,
    normalize_type_name,
    ros2msg_schema,
    split_type_name,
)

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
    return compile_decoder(type_name, split_schema(schema_text, type_name))


def compile_decoder(type_name: str, texts: dict[str, str]) -> Callable[[bytes], Any]:
    """:func:`cdr_decoder` from the .msg texts by type name (message_definitions)."""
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


def compile_encoder(type_name: str, texts: dict[str, str]) -> Callable[[dict[str, Any]], bytes]:
    """An encoder of whole messages, {dotted field path: value} -> CDR bytes (little-endian),
    from the .msg texts by type name (message_definitions): for messages whose arrays change
    from one sample to the next (a snapshot of the grid), which a :class:`FixedLayout` cannot
    hold. A field left out is its type's default (0, "", empty); a primitive array is written
    from any sequence or numpy array in one call. rclpy's deserializer reads what it writes
    back as the message it was given (test/test_wire.py); padding is zeros."""
    writers: list[Callable[[bytearray, dict[str, Any]], None]] = []
    paths: list[str] = []

    def scalar_writer(path: str, type_name: str) -> Callable:
        packer = struct.Struct("<" + _code(type_name))
        size, default = packer.size, (False if type_name == "bool" else 0)

        def write(buf: bytearray, values: dict[str, Any]) -> None:
            if size > 1:
                _pad_to(buf, size)
            buf += packer.pack(values.get(path, default))

        return write

    def string_writer(path: str) -> Callable:
        def write(buf: bytearray, values: dict[str, Any]) -> None:
            data = values.get(path, "").encode("utf-8") + b"\0"
            _pad_to(buf, 4)
            buf += len(data).to_bytes(4, "little") + data

        return write

    def array_writer(path: str, type_name: str, count: int) -> Callable:
        dtype = np.dtype("<" + _PRIMITIVE_DTYPES[type_name])

        empty = () if count < 0 else np.zeros(count, dtype=dtype)  # a fixed array: zeros

        def write(buf: bytearray, values: dict[str, Any]) -> None:
            value = values.get(path, empty)
            data = np.frombuffer(value, dtype=dtype) if isinstance(value, (bytes, bytearray)) \
                else np.asarray(value, dtype=dtype)  # bytes: a uint8 array (a run id)
            if count < 0:
                _pad_to(buf, 4)
                buf += len(data).to_bytes(4, "little")
            elif len(data) != count:
                raise ValueError(f"{path}: {count} elements expected, got {len(data)}")
            if len(data) and dtype.itemsize > 1:
                _pad_to(buf, dtype.itemsize)
            buf += data.tobytes()

        return write

    def lay_out(typ: str, prefix: str) -> None:
        if typ not in texts:
            raise SchemaError(f"no definition of {typ} (needed by {type_name})")
        for f in parse_fields(texts[typ], split_type_name(typ)[0]):
            path = prefix + f.name
            if f.type in _PRIMITIVE_DTYPES or f.type == "string":
                paths.append(path)
            if f.type in _PRIMITIVE_DTYPES:
                writers.append(scalar_writer(path, f.type) if f.array is None
                               else array_writer(path, f.type, f.array))
            elif f.array is not None:
                raise SchemaError(f"{type_name}.{path}: arrays of {f.type} are not supported "
                                  "by the encoder")
            elif f.type == "string":
                writers.append(string_writer(path))
            else:
                lay_out(f.type, path + ".")

    lay_out(normalize_type_name(type_name), "")
    known = frozenset(paths)

    def encode(values: dict[str, Any]) -> bytes:
        if not values.keys() <= known:  # a misspelt field would silently be its default
            raise SchemaError(f"{type_name} has no fields {sorted(values.keys() - known)}")
        buf = bytearray(_ENCAPSULATION_LE)
        for write in writers:
            write(buf, values)
        return bytes(buf)

    return encode


def compile_bytes_field_reader(type_name: str, texts: dict[str, str], name: str
                               ) -> Callable[[bytes], bytes] | None:
    """A reader of one top-level fixed-size byte array (``uint8[16] run_id``) from CDR bytes,
    without decoding the rest: its offset is found by walking the fields before it (the
    strings' and sequences' lengths read from the bytes). None when the type has no such
    field (a recording's older layout, /clock). For a reader that looks at every message of
    a run (the recorder's run filter) without paying a whole decode of a 6 kB snapshot."""
    type_name = normalize_type_name(type_name)
    steps: list[tuple[str, int, int]] = []  # (what, alignment, size) of the fields before

    def walk(typ: str, top: bool) -> tuple[int, int] | None:
        for f in parse_fields(texts[typ], split_type_name(typ)[0]):
            nested = f.type not in _PRIMITIVE_DTYPES and f.type != "string"
            if top and f.name == name:
                if nested or f.array is None or f.array < 0 or _PRIMITIVE_SIZES[f.type] != 1:
                    raise SchemaError(f"{type_name}.{name} is not a fixed-size byte array")
                return (1, f.array)
            if nested and f.array is None:
                walk(f.type, False)
            elif nested:
                raise SchemaError(f"{type_name}: arrays of {f.type} before {name}")
            elif f.type == "string":
                steps.append(("string" if f.array is None else "strings", 4, 1))
            elif f.array is None:
                size = _PRIMITIVE_SIZES[f.type]
                steps.append(("scalar", size, size))
            elif f.array < 0:
                steps.append(("sequence", _PRIMITIVE_SIZES[f.type], _PRIMITIVE_SIZES[f.type]))
            else:
                size = _PRIMITIVE_SIZES[f.type]
                steps.append(("scalar", size, size * f.array))
        return None

    target = walk(type_name, True)
    if target is None:
        return None
    length = target[1]
    if any(what == "strings" for what, _, _ in steps):
        raise SchemaError(f"{type_name}: string arrays before {name}")
    uint32 = struct.Struct("<I").unpack_from

    def read(data: bytes) -> bytes:
        if data[1] != 1:
            raise ValueError("not little-endian CDR")
        pos = _HEADER
        for what, align, size in steps:
            pos += -(pos - _HEADER) % align
            if what == "scalar":
                pos += size
                continue
            (count,) = uint32(data, pos)
            pos += 4
            if what == "sequence" and count:
                pos += -(pos - _HEADER) % align
            pos += count * size
        if pos + length > len(data):
            raise ValueError(f"{type_name}: {len(data)} bytes, too short for {name}")
        return bytes(data[pos:pos + length])

    return read


# ----------------------------------------------------------------------------- fixed layout
_ENCAPSULATION_LE = b"\x00\x01\x00\x00"  # CDR_LE, options 0
_HEADER = 4


def _pad_to(buf: bytearray, size: int) -> None:
    """Zero padding to the next multiple of size, counted from after the encapsulation
    header (CDR's alignment rule; the encoders' one copy of it)."""
    rem = (len(buf) - _HEADER) % size
    if rem:
        buf += bytes(size - rem)


def message_definitions(type_name: str, resolver: MsgResolver | None = None) -> dict[str, str]:
    """{pkg/msg/Type: .msg text} of a type and everything it depends on."""
    return split_schema(ros2msg_schema(type_name, resolver), type_name)


@dataclass(frozen=True)
class _Slot:
    path: str  # dotted field path, e.g. "header.stamp.sec"
    code: str  # struct code
    offset: int  # from the start of the serialized message (encapsulation header included)


class FixedLayout:
    """A message type with given values for some fields, as one fixed byte layout.

    ``fixed`` maps dotted field paths (``"header.frame_id"``, ``"machine_index"``) to values;
    every string and sequence must be among them (their lengths set the layout), scalars may
    be. The remaining scalars are the *slots*, in wire order: :meth:`encode` takes their
    values in that order, :meth:`decode` returns them (or None when the bytes do not have
    this layout: another length, another constant, big-endian; the caller then uses the
    general decoder).
    """

    def __init__(self, type_name: str, fixed: dict[str, Any],
                 definitions: dict[str, str] | None = None) -> None:
        self.type_name = normalize_type_name(type_name)
        self._texts = definitions if definitions is not None else message_definitions(
            self.type_name)
        self._fixed = dict(fixed)
        self._image = bytearray(_ENCAPSULATION_LE)
        self._constant: list[tuple[int, int]] = [(0, 2)]  # encapsulation kind
        self._slots: list[_Slot] = []
        self._used: set[str] = set()
        self._lay_out(self.type_name, "")
        unused = set(self._fixed) - self._used
        if unused:
            raise SchemaError(f"{self.type_name} has no fields {sorted(unused)}")
        self.size = len(self._image)
        self.slots = tuple(s.path for s in self._slots)
        self._runs = self._compile_runs()
        self._compile_reader()

    # --- building ------------------------------------------------------------------------
    def _put(self, code: str, value: Any) -> None:
        size = struct.calcsize("<" + code)
        _pad_to(self._image, size)
        start = len(self._image)
        self._image += struct.pack("<" + code, value)
        self._constant.append((start, len(self._image)))

    def _lay_out(self, typ: str, prefix: str) -> None:
        if typ not in self._texts:
            raise SchemaError(f"no definition of {typ} (needed by {self.type_name})")
        for f in parse_fields(self._texts[typ], split_type_name(typ)[0]):
            path = prefix + f.name
            if f.type not in _PRIMITIVE_DTYPES and f.type != "string" and f.array is None:
                self._lay_out(f.type, path + ".")
                continue
            if path not in self._fixed and (code := _slot_code(f)) is not None:
                size = struct.calcsize("<" + code)
                _pad_to(self._image, _PRIMITIVE_SIZES[f.type])
                self._slots.append(_Slot(path, code, len(self._image)))
                self._image += bytes(size)
                continue
            if path not in self._fixed:
                raise SchemaError(f"{self.type_name}.{path} has a variable length: give its "
                                  "value in fixed")
            self._used.add(path)
            self._constant_field(f, self._fixed[path], path)

    def _constant_field(self, f: MsgField, value: Any, path: str) -> None:
        if f.array is None and f.type == "string":
            self._put_string(value)
        elif f.array is None:
            self._put(_code(f.type), value)
        elif f.type in _PRIMITIVE_DTYPES:
            values = list(value)
            if f.array < 0:
                self._put("I", len(values))
            elif len(values) != f.array:
                raise SchemaError(f"{path}: {f.array} elements expected, got {len(values)}")
            for v in values:
                self._put(_code(f.type), v)
        else:
            raise SchemaError(f"{self.type_name}.{path}: arrays of {f.type} are not supported "
                              "in a fixed layout")

    def _put_string(self, text: str) -> None:
        data = text.encode("utf-8") + b"\0"
        self._put("I", len(data))
        start = len(self._image)
        self._image += data
        self._constant.append((start, len(self._image)))

    def _compile_runs(self) -> list[tuple[int, struct.Struct, int, int]]:
        """Slots grouped into runs with only padding between them: (offset, struct, first
        slot, end slot). Padding is packed as zero bytes."""
        runs = []
        i = 0
        while i < len(self._slots):
            start = self._slots[i].offset
            fmt, pos, j = "<", start, i
            while j < len(self._slots):
                slot = self._slots[j]
                if slot.offset != pos and self._is_constant(pos, slot.offset):
                    break
                fmt += "x" * (slot.offset - pos) + slot.code
                pos = slot.offset + struct.calcsize(slot.code)
                j += 1
            runs.append((start, struct.Struct(fmt), i, j))
            i = j
        return runs

    def _compile_reader(self) -> None:
        """One struct over the whole message (after the encapsulation header): the slots as
        their values, every constant region as one bytes item, padding skipped. Reading is
        one unpack, then the constants compared and the slots picked."""
        items = [(s.offset, s.code, struct.calcsize("<" + s.code), True) for s in self._slots]
        items += [(a, f"{b - a}s", b - a, False) for a, b in _merge(self._constant) if a >= _HEADER]
        fmt, pos, slot_at, constant_at = "<", _HEADER, [], []
        for k, (offset, code, size, is_slot) in enumerate(sorted(items)):
            fmt += "x" * (offset - pos) + code
            pos = offset + size
            (slot_at if is_slot else constant_at).append(k)
        self._whole = struct.Struct(fmt)
        self._pick_slots = _picker(slot_at)
        self._pick_constants = _picker(constant_at)
        self._constants = self._pick_constants(self._whole.unpack_from(self._image, _HEADER))

    def _is_constant(self, start: int, end: int) -> bool:
        return any(a < end and start < b for a, b in self._constant)

    # --- use --------------------------------------------------------------------------------
    def encode(self, *values: Any) -> bytes:
        """The serialized message with these slot values (in ``slots`` order)."""
        buf = bytearray(self._image)
        for offset, packer, a, b in self._runs:
            packer.pack_into(buf, offset, *values[a:b])
        return bytes(buf)

    def decode(self, data: bytes) -> tuple | None:
        """Slot values of a serialized message, or None when it does not have this layout."""
        if len(data) < self.size or data[1] != 1 or data[0] != 0:
            return None
        items = self._whole.unpack_from(data, _HEADER)
        if self._pick_constants(items) != self._constants:
            return None
        return self._pick_slots(items)


def _picker(indices: list[int]) -> Callable[[tuple], tuple]:
    """items -> tuple of the items at these indices (itemgetter, always a tuple)."""
    if len(indices) == 1:
        k = indices[0]
        return lambda items: (items[k],)
    if not indices:
        return lambda items: ()
    return operator.itemgetter(*indices)


_PRIMITIVE_SIZES = {name: np.dtype(code).itemsize for name, code in _PRIMITIVE_DTYPES.items()}


def _slot_code(f: MsgField) -> str | None:
    """struct code of a field that can be a slot: a primitive scalar, or a fixed-size byte
    array (one ``bytes`` value); None for anything of variable length."""
    if f.type not in _PRIMITIVE_DTYPES:
        return None
    if f.array is None:
        return _code(f.type)
    if f.array > 0 and _PRIMITIVE_SIZES[f.type] == 1 and f.type != "bool":
        return f"{f.array}s"
    return None


def _code(type_name: str) -> str:
    if type_name == "bool":
        return "?"
    return _STRUCT_CODES[np.dtype(_PRIMITIVE_DTYPES[type_name]).str[1:]]


def _merge(ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for a, b in sorted(ranges):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _scalar_paths(typ: str, texts: dict[str, str], prefix: str = "") -> list[str]:
    """Dotted paths of the fields that can be slots, in wire order."""
    out: list[str] = []
    for f in parse_fields(texts[typ], split_type_name(typ)[0]):
        if f.type not in _PRIMITIVE_DTYPES and f.type != "string" and f.array is None:
            out += _scalar_paths(f.type, texts, f"{prefix}{f.name}.")
        elif _slot_code(f) is not None:
            out.append(prefix + f.name)
    return out


def _flatten(msg: Any, typ: str, texts: dict[str, str], prefix: str = "") -> dict[str, Any]:
    """Every field of a decoded message by dotted path (nested messages walked into)."""
    out: dict[str, Any] = {}
    for f in parse_fields(texts[typ], split_type_name(typ)[0]):
        value = getattr(msg, f.name)
        if f.type not in _PRIMITIVE_DTYPES and f.type != "string" and f.array is None:
            out.update(_flatten(value, f.type, texts, f"{prefix}{f.name}."))
        elif isinstance(value, np.ndarray):
            out[prefix + f.name] = value.tobytes() if _slot_code(f) and f.array else \
                value.tolist()
        else:
            out[prefix + f.name] = value
    return out


class ScalarReader:
    """Reads the scalar fields of one message type from CDR bytes, fast when the senders'
    strings repeat: the layout of each distinct set of strings (a controller's name, its
    machine's frame id) is learnt from the first message that has it (read by the general
    decoder) and kept, the most recent few, for the next ones.

    ``slots`` are the scalar fields in wire order (the same for every learnt layout);
    :meth:`read` returns their values as a tuple.
    """

    def __init__(self, type_name: str, definitions: dict[str, str] | None = None,
                 keep: int = 4) -> None:
        self.type_name = normalize_type_name(type_name)
        self._texts = definitions if definitions is not None else message_definitions(
            self.type_name)
        self._general = compile_decoder(self.type_name, self._texts)
        self._keep = keep
        self._layouts: list[FixedLayout] = []
        self.slots: tuple[str, ...] = tuple(_scalar_paths(self.type_name, self._texts))
        self.learnt = 0  # layouts learnt so far (a rising count: senders vary their strings)

    def read(self, data: bytes) -> tuple:
        """Slot values of a message (ValueError/struct.error on bytes that are not one)."""
        for layout in self._layouts:
            values = layout.decode(data)
            if values is not None:
                return values
        flat = _flatten(self._general(data), self.type_name, self._texts)
        if data[1] == 1:  # little-endian: learn its layout (big-endian ones stay general)
            self._learn(flat)
        return tuple(flat[p] for p in self.slots)

    def _learn(self, flat: dict[str, Any]) -> None:
        fixed = {p: v for p, v in flat.items() if isinstance(v, (str, list))}
        layout = FixedLayout(self.type_name, fixed, self._texts)
        assert layout.slots == self.slots, (layout.slots, self.slots)
        self._layouts = [layout, *self._layouts[: self._keep - 1]]
        self.learnt += 1
