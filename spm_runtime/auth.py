"""Authenticated commands and measurements: run ids, per-machine keys, tags and key files (no ROS
import).

Every run has a fresh random run id and a secret. Machine j's key for the run is
HMAC-SHA256(secret, run_id || j), so a key that leaks (a log, a core dump of one controller)
gives away no other machine's key and nothing of another run. A command carries the run id
and a tag, HMAC-SHA256(key_j, machine || step || u || status || run_id), over a fixed byte
form of those fields (big-endian integers, u as its IEEE 754 double). The simulator recomputes
the tag from the fields it reads and compares in constant time (``hmac.compare_digest``); the
step number is the replay counter (a command is valid for one step of one run only). The
simulator tags each measurement with the same machine key, HMAC-SHA256(key_j, machine || bus ||
step || stamp || quantities || run_id), and a controller answers only a sample whose tag it
verifies.

The secret reaches the simulator through the run's key file, readable by its owner only (mode
0600); each controller gets a machine key file with its own machine's key and the run id only,
so a controller (or a host of a deployment) that leaks its file gives away no other machine's
key. The launcher writes all of them per run; ``ros2 run`` users make their own with

    python -m spm_runtime.auth new run.key
    python -m spm_runtime.auth machines run.key keys/ --machines 1-54

and pass ``-p auth.key_file:=run.key`` to the simulator and
``-p auth.key_file:=keys/machine_07.key`` to machine 7's controller. The threat model
(what this stops, what only DDS Security would): docs/security.md.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import json
import logging
import os
import secrets
import shutil
import stat
import struct
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from spm_runtime.deployment import DeploymentError, machine_indices
from spm_sim.interface import MachineId

LOG = logging.getLogger("spm_aec.auth")

RUN_ID_BYTES = 16  # ExcitationCommand.run_id, MachineMeasurement.run_id (uint8[16])
TAG_BYTES = 32  # ExcitationCommand.auth_tag (uint8[32]): the full HMAC-SHA256, not truncated
SECRET_BYTES = 32
NO_RUN_ID = bytes(RUN_ID_BYTES)  # a message that carries none (all zeros: never a run's id)
NO_TAG = bytes(TAG_BYTES)
KEY_FILE_PARAMETER = "auth.key_file"
# A command (at the simulator) or a sample (at a controller) for a step more than this many
# steps before the newest is a replay, not a late copy: the lockstep's own re-sends arrive within
# a step or two of the original (deadline 2 s), and a genuine duplicate is recognised by its
# tag anyway (docs/security.md).
REPLAY_WINDOW_STEPS = 16
_FORMAT = 1
_COMMAND = struct.Struct(">HQdB")  # machine_index, step, u, status: the tagged fields
# a measurement's tagged fields: machine_index, bus, step, stamp sec and nanosec, the seven
# quantities (spm_sim.measurement.LocalMeasurement.QUANTITIES). 94 bytes with the run id
# against a command's 35: one key tags both, and no command's bytes are a sample's.
_MEASUREMENT = struct.Struct(">HIQiI7d")


class KeyFileError(ValueError):
    """A key file that is missing, malformed or readable by others."""


@dataclass(frozen=True)
class RunKeys:
    """A run's id and secret; each machine's key derived from them."""

    run_id: bytes
    secret: bytes

    def __post_init__(self) -> None:
        if len(self.run_id) != RUN_ID_BYTES or self.run_id == NO_RUN_ID:
            raise KeyFileError(f"a run id is {RUN_ID_BYTES} bytes, not all zero")
        if len(self.secret) < SECRET_BYTES:
            raise KeyFileError(f"a run secret is at least {SECRET_BYTES} bytes")

    @classmethod
    def fresh(cls, run_id: bytes | None = None) -> RunKeys:
        """A new secret, for a new run id (or a given one: replaying a recorded run)."""
        return cls(secrets.token_bytes(RUN_ID_BYTES) if run_id is None else run_id,
                   secrets.token_bytes(SECRET_BYTES))

    def machine_key(self, machine: int) -> bytes:
        """Machine's key of this run: HMAC-SHA256(secret, run_id || machine as uint16 BE)."""
        return hmac.digest(self.secret, self.run_id + struct.pack(">H", int(machine)), "sha256")

    def signer(self, machine: int) -> CommandSigner:
        return CommandSigner(self.machine_key(machine), self.run_id)

    @property
    def run_label(self) -> str:
        """The run id in hex (logs, events): it is public, the secret is not."""
        return self.run_id.hex()


@dataclass(frozen=True)
class MachineKey:
    """One machine's key of a run (a controller's key file): it signs that machine's commands
    and no other's."""

    run_id: bytes
    machine: int
    key: bytes

    def __post_init__(self) -> None:
        if len(self.run_id) != RUN_ID_BYTES or self.run_id == NO_RUN_ID:
            raise KeyFileError(f"a run id is {RUN_ID_BYTES} bytes, not all zero")
        if len(self.key) != TAG_BYTES:
            raise KeyFileError(f"a machine key is {TAG_BYTES} bytes")

    def signer(self, machine: int) -> CommandSigner:
        if int(machine) != self.machine:
            raise KeyFileError(f"this key file holds machine {self.machine}'s key, not "
                               f"machine {int(machine)}'s")
        return CommandSigner(self.key, self.run_id)

    @property
    def run_label(self) -> str:
        return self.run_id.hex()


def command_bytes(machine: int, step: int, u: float, status: int, run_id: bytes) -> bytes:
    """The tagged byte form of a command's fields."""
    return _COMMAND.pack(int(machine), int(step), float(u), int(status)) + bytes(run_id)


def parse_run_id(text: str) -> bytes:
    """A run id given in hex (a parameter, a recording's metadata); ValueError names it."""
    try:
        run_id = bytes.fromhex(text)
    except ValueError:
        run_id = b""
    if len(run_id) != RUN_ID_BYTES or run_id == NO_RUN_ID:
        raise ValueError(f"run id {text!r}: {2 * RUN_ID_BYTES} hex digits expected, not all "
                         "zero")
    return run_id


def measurement_bytes(machine: int, bus: int, step: int, sec: int, nanosec: int,
                      quantities: tuple[float, ...] | list[float], run_id: bytes) -> bytes:
    """The tagged byte form of a measurement's fields (quantities in
    LocalMeasurement.QUANTITIES order)."""
    return _MEASUREMENT.pack(int(machine), int(bus), int(step), int(sec), int(nanosec),
                             *quantities) + bytes(run_id)


class Sha256Mac:
    """HMAC-SHA256 of one key (RFC 2104) with the key's inner and outer SHA-256 states made
    once: a tag continues copies of them. The same function as ``hmac.digest(key, message,
    "sha256")`` (test/test_auth.py), for about half its CPU on a command's 43 bytes: OpenSSL 3,
    behind hmac.digest, looks the MAC algorithm up again on every call (docs/performance.md).
    A tag is computed twice per machine and step, by the controller and by the simulator."""

    __slots__ = ("_inner", "_outer")
    BLOCK = 64  # SHA-256's block size, bytes
    _IPAD = bytes(b ^ 0x36 for b in range(256))  # translation tables: key XOR ipad / opad
    _OPAD = bytes(b ^ 0x5C for b in range(256))

    def __init__(self, key: bytes) -> None:
        if len(key) > self.BLOCK:
            key = hashlib.sha256(key).digest()
        key = key.ljust(self.BLOCK, b"\0")
        self._inner = hashlib.sha256(key.translate(self._IPAD))
        self._outer = hashlib.sha256(key.translate(self._OPAD))

    def digest(self, message: bytes) -> bytes:
        inner = self._inner.copy()
        inner.update(message)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()


@dataclass(frozen=True)
class CommandSigner:
    """One machine's key and the run id: tags commands (controller) and checks them
    (simulator)."""

    key: bytes
    run_id: bytes
    _mac: Sha256Mac = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_mac", Sha256Mac(self.key))

    def tag(self, machine: int, step: int, u: float, status: int) -> bytes:
        """HMAC-SHA256(key, the command's tagged bytes)."""
        return self._mac.digest(command_bytes(machine, step, u, status, self.run_id))

    def valid(self, machine: int, step: int, u: float, status: int, tag: bytes) -> bool:
        """Whether tag is this run's tag of these fields (constant-time comparison)."""
        return hmac.compare_digest(self.tag(machine, step, u, status), bytes(tag))

    def sample_tag(self, machine: int, bus: int, step: int, sec: int, nanosec: int,
                   quantities: tuple[float, ...] | list[float]) -> bytes:
        """HMAC-SHA256(key, the measurement's tagged bytes): the simulator tags each sample."""
        return self._mac.digest(measurement_bytes(machine, bus, step, sec, nanosec, quantities,
                                                  self.run_id))

    def sample_valid(self, machine: int, bus: int, step: int, sec: int, nanosec: int,
                     quantities: tuple[float, ...] | list[float], tag: bytes) -> bool:
        """Whether tag is this run's tag of the sample's fields (a controller's first check)."""
        return hmac.compare_digest(self.sample_tag(machine, bus, step, sec, nanosec,
                                                   quantities), bytes(tag))


# ----------------------------------------------------------------------------- key files
def _write_private(path: Path, doc: dict) -> Path:
    """doc as JSON to a new file readable by its owner only (refuses to overwrite)."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(json.dumps(doc) + "\n")
    return path


def write_key_file(path: Path, keys: RunKeys) -> Path:
    """The run's key file (run id and secret: the simulator's), new, mode 0600."""
    return _write_private(path, {"format": _FORMAT, "run_id": keys.run_id.hex(),
                                 "secret": keys.secret.hex()})


def run_key_file(path: str | Path) -> RunKeys:
    """A run key file (with the secret), as the simulator and the launcher need it."""
    keys = read_key_file(path)
    if not isinstance(keys, RunKeys):
        raise KeyFileError(f"{KEY_FILE_PARAMETER} {path}: machine {keys.machine}'s key file; "
                           "the simulator needs the run's key file (with its secret)")
    return keys


def write_machine_key_file(path: Path, keys: RunKeys, machine: int) -> Path:
    """Machine's key of the run (and the run id, nothing else) to a new 0600 file."""
    return _write_private(path, {"format": _FORMAT, "run_id": keys.run_id.hex(),
                                 "machine": int(machine),
                                 "key": keys.machine_key(machine).hex()})


def machine_key_path(directory: Path, machine: int) -> Path:
    """Where a directory of machine key files holds machine's: DIR/machine_07.key."""
    return Path(directory) / f"{MachineId(machine).name}.key"


def write_machine_key_files(keys: RunKeys, machines, directory: Path) -> Path:
    """One machine key file per machine in directory (made with mode 0700 if missing)."""
    directory = Path(directory)
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    for machine in machines:
        write_machine_key_file(machine_key_path(directory, int(machine)), keys, int(machine))
    return directory


def read_key_file(path: str | Path) -> RunKeys | MachineKey:
    """The run's keys (a run key file) or one machine's (a machine key file); KeyFileError
    when it is missing, malformed, or readable or writable by anyone but its owner (as ssh
    refuses such a private key)."""
    if not str(path):
        raise KeyFileError(f"parameter {KEY_FILE_PARAMETER} is required: the run's key file "
                           "(python -m spm_runtime.auth new FILE makes one)")
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except OSError as exc:
        raise KeyFileError(f"{KEY_FILE_PARAMETER} {path}: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"{KEY_FILE_PARAMETER} {path}: mode {stat.S_IMODE(mode):04o}, "
                           "others may read it (chmod 600)")
    try:
        doc = json.loads(text)
        if doc.get("format") != _FORMAT:
            raise ValueError(f"format {doc.get('format')!r}, expected {_FORMAT}")
        if "secret" in doc:
            return RunKeys(bytes.fromhex(doc["run_id"]), bytes.fromhex(doc["secret"]))
        return MachineKey(bytes.fromhex(doc["run_id"]), int(doc["machine"]),
                          bytes.fromhex(doc["key"]))
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise KeyFileError(f"{KEY_FILE_PARAMETER} {path}: not a key file ({exc})") from None


def private_directory() -> Path:
    """A new directory only this user can enter (mode 0700), for a run's key files."""
    return Path(tempfile.mkdtemp(prefix="spm_aec_run_"))


def remove_private_directory(directory: Path | None) -> None:
    if directory is not None:
        shutil.rmtree(directory, ignore_errors=True)


def private_key_file() -> Path:
    """A fresh run id and secret in a new file only this user can read (the launcher's, one
    per run), in a private directory of its own; removed with remove_private_key_file."""
    return write_key_file(private_directory() / "run.key", RunKeys.fresh())


def remove_private_key_file(path: Path | None) -> None:
    if path is not None:
        remove_private_directory(Path(path).parent)


def main(argv: list[str] | None = None) -> int:
    """python -m spm_runtime.auth new FILE | machines RUN_KEY DIR --machines 1-27 ..."""
    parser = argparse.ArgumentParser(prog="python -m spm_runtime.auth",
                                     description="make a run's key files (docs/security.md)")
    sub = parser.add_subparsers(dest="command", required=True)
    new = sub.add_parser("new", help="write a fresh run id and secret to a new file (0600)")
    new.add_argument("file", type=Path)
    machines = sub.add_parser("machines", help="write machine key files (one machine's key "
                                               "each) from a run key file, into DIR (0700)")
    machines.add_argument("run_key", type=Path)
    machines.add_argument("directory", type=Path)
    machines.add_argument("--machines", nargs="+", action="extend", required=True,
                          metavar="N|A-B", help="1-based machine indices or ranges a-b "
                                                "(repeated, they add up)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        if args.command == "new":
            keys = RunKeys.fresh()
            write_key_file(args.file, keys)
            LOG.info("wrote %s (run id %s)", args.file, keys.run_label)
        else:
            keys = run_key_file(args.run_key)
            indices = machine_indices("--machines", "--machines", args.machines)
            write_machine_key_files(keys, indices, args.directory)
            LOG.info("wrote %d machine key files to %s (run id %s)", len(indices),
                     args.directory, keys.run_label)
    except FileExistsError as exc:
        LOG.error("%s exists: not overwritten", exc.filename)
        return 2
    except (KeyFileError, DeploymentError) as exc:
        LOG.error("%s", exc)
        return 2
    except OSError as exc:
        LOG.error("%s: %s", exc.filename, exc.strerror)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
