"""What the case readers share: their errors, their result, and the unsupported-record rule.

Every reader (spm_sim.matpower_file, spm_sim.psse_raw, spm_sim.psse_dyr; CSV tables in
spm_sim.case) returns MATPOWER matrices (MATPOWER units: MW, MVAr, degrees, pu on base_mva)
in a CaseTables; spm_sim.case turns them into a Case. docs/cases.md says what each format
gives, what is ignored and what is refused.

Unsupported records (a record the power flow would need but the project does not model: a dc
line, a FACTS device, ...): by default the reader raises UnsupportedRecordError naming every
such record, its file and line. With drop_unsupported=True the records are left out and one
UnsupportedRecordWarning lists them. Records that do not enter a power flow (areas, zones,
owners, costs, names) are ignored with a line in CaseTables.notes.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class CaseError(ValueError):
    """A case that cannot be read (names the file and what is wrong)."""


class CaseFileError(CaseError):
    """A malformed case file: names the file and, where there is one, the line."""

    def __init__(self, path: Path | str, line: int | None, message: str) -> None:
        where = f"{path}:{line}" if line else f"{path}"
        super().__init__(f"{where}: {message}")
        self.path = Path(path)
        self.line = line


class UnsupportedRecordError(CaseError):
    """Records of a kind the project does not model (each named with file and line)."""


class UnsupportedRecordWarning(UserWarning):
    """Unsupported records left out because drop_unsupported was asked for."""


@dataclass(frozen=True)
class Unsupported:
    """One unsupported record: what it is, where it is."""

    what: str
    path: Path
    line: int

    def __str__(self) -> str:
        return f"{self.what} ({self.path}:{self.line})"


def settle_unsupported(found: list[Unsupported], drop: bool, hint: str) -> list[str]:
    """Raise for unsupported records, or (drop) warn once listing them; notes to keep."""
    if not found:
        return []
    listing = "; ".join(map(str, found))
    if not drop:
        raise UnsupportedRecordError(
            f"{len(found)} unsupported record(s): {listing}. {hint}")
    warnings.warn(f"dropped {len(found)} unsupported record(s): {listing}",
                  UnsupportedRecordWarning, stacklevel=3)
    return [f"dropped unsupported: {u}" for u in found]


@dataclass
class CaseTables:
    """A case as MATPOWER matrices (rows of bus, gen, branch; MATPOWER column order)."""

    name: str
    base_mva: float
    bus: np.ndarray
    gen: np.ndarray
    branch: np.ndarray
    source: str
    notes: list[str] = field(default_factory=list)
