"""PSS/E dynamics data (``.dyr``): its records read, its models listed and checked.

A dyr file is a sequence of records ``BUS 'MODEL' ID  p1 p2 ... /`` that may span lines and
end with '/' (PSS/E POM, "Dynamics Data File"). Reading a case checks each record's model: a
model the project simulates (SIMULATED) passes; any other is an unsupported record (refused
naming model, file and line, or left out with a warning under drop_unsupported). A scenario
with ``dynamics: dyr`` simulates the file's models (their parameters read by
spm_sim.dynamics.load_dyr_dynamics); other scenarios take their dynamic data from their
``dynamics:`` file.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from spm_sim.case_io import CaseFileError, Unsupported, settle_unsupported

# the models read and simulated (spm_sim.dynamics.load_dyr_dynamics): machines, exciters,
# governors, stabilizers
SIMULATED = ("GENROU", "GENSAL", "GENCLS", "TGOV1", "IEEEX1", "EXDC2", "EXST1", "ESST3A",
             "ESDC2A", "SEXS", "IEEEG1", "IEEEST", "ST2CUT")


@dataclass(frozen=True)
class DyrRecord:
    model: str
    bus: int | None  # None: the record names no bus (not a PSS/E model record)
    id: str
    line: int  # where the record starts
    params: tuple[str, ...]  # the fields after the id, as written (numbers read by the model)

    @property
    def n_params(self) -> int:
        return len(self.params)


def read_dyr(path: Path | str) -> list[DyrRecord]:
    """The records of a dyr file (CaseFileError naming file and line when malformed)."""
    path = Path(path)
    try:
        text = path.read_text(errors="strict").replace("\r\n", "\n")
    except (OSError, UnicodeDecodeError) as exc:
        raise CaseFileError(path, None, f"cannot read the file ({exc})") from exc
    out: list[DyrRecord] = []
    pending: list[str] = []
    start = 0
    for n, line in enumerate(text.split("\n"), start=1):
        body = line
        while True:
            if not pending and body.strip():
                start = n
            if "/" not in body:
                if body.strip():
                    pending.append(body)
                break
            head, body = body.split("/", 1)
            pending.append(head)
            record = " ".join(pending).strip()
            pending = []
            if record:
                out.append(_record(path, start, record))
            body = ""  # the rest of a line after '/' is a comment
    if any(p.strip() for p in pending):
        raise CaseFileError(path, start, "the record starting here never ends with '/'")
    return out


def _record(path: Path, line: int, record: str) -> DyrRecord:
    parts = record.split("'")
    if len(parts) < 3:
        raise CaseFileError(path, line, f"record {record[:40]!r}: expected BUS 'MODEL' ID ...")
    first = parts[0].replace(",", " ").split()
    if not first:
        raise CaseFileError(path, line, f"record {record[:40]!r}: the bus number before "
                            f"'{parts[1].strip()}' is missing")
    try:
        bus: int | None = int(float(first[0]))
    except ValueError:
        bus = None  # not a PSS/E record: e.g. ANDES's "Line 'Toggle' ..." extension
    rest = " ".join(parts[2:]).replace(",", " ").split()
    if not rest:
        raise CaseFileError(path, line, f"record of {parts[1].strip()}: the machine id is "
                            "missing")
    return DyrRecord(parts[1].strip(), bus, rest[0], line, tuple(rest[1:]))


def check_dyr(path: Path | str, drop_unsupported: bool = False) -> list[str]:
    """Notes on a dyr file's models; UnsupportedRecordError for models outside SIMULATED."""
    path = Path(path)
    records = read_dyr(path)
    bad = [Unsupported(f"dyr model {r.model} at bus {r.bus} id {r.id}" if r.bus is not None
                       else f"dyr record {r.model} (not a PSS/E model record: no bus number)",
                       path, r.line)
           for r in records if r.model.upper() not in SIMULATED or r.bus is None]
    notes = settle_unsupported(bad, drop_unsupported,
                               f"Models read: {', '.join(SIMULATED)}; or use "
                               "'case: {raw: FILE, dyr: FILE, drop_unsupported: true}'.")
    count = Counter(r.model.upper() for r in records
                    if r.model.upper() in SIMULATED and r.bus is not None)
    listing = ", ".join(f"{m} x{c}" for m, c in sorted(count.items()))
    notes.append(f"dyr {path.name}: {listing or 'no records'} (models checked; a scenario "
                 "with dynamics: dyr simulates them)")
    return notes
