"""Case data: a Case in MATPOWER units, read from CSV tables, a MATPOWER .m file or PSS/E raw.

A case is named by a CaseSpec (or a plain string): a directory of CSV tables, a name under
config/, a MATPOWER ``.m`` file (spm_sim.matpower_file) or a PSS/E ``.raw`` file
(spm_sim.psse_raw, with an optional ``.dyr`` whose models are listed and checked here,
spm_sim.psse_dyr, and simulated with a scenario's ``dynamics: dyr``). docs/cases.md tells the
formats, what is ignored and what is refused.

A case directory holds
  case.yaml   - name, base_mva, source
  bus.csv     - MATPOWER bus matrix, header = MATPOWER column names (BUS_I, BUS_TYPE, ...)
  gen.csv     - MATPOWER gen matrix (at least GEN_BUS ... PMIN)
  branch.csv  - MATPOWER branch matrix (F_BUS ... ANGMAX)
Columns and units are MATPOWER's (caseformat, MATPOWER User's Manual, Appendix B): powers in
MW/MVAr, angles in degrees, impedances in pu on base_mva. Extra columns are kept but unused.
Any MATPOWER case written this way loads (e.g. the small test cases in test/data/).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from spm_sim.case_io import CaseError, CaseTables
from spm_sim.matpower_file import read_matpower
from spm_sim.paths import config_dir, read_yaml
from spm_sim.psse_dyr import check_dyr
from spm_sim.psse_raw import read_raw

__all__ = [
    "Case",
    "CaseError",
    "CaseSpec",
    "load_case",
    "resolve_case",
    "resolve_case_dir",
    "write_case_dir",
]

BUS_COLUMNS = ("BUS_I", "BUS_TYPE", "PD", "QD", "GS", "BS", "BUS_AREA", "VM", "VA",
               "BASE_KV", "ZONE", "VMAX", "VMIN")
GEN_COLUMNS = ("GEN_BUS", "PG", "QG", "QMAX", "QMIN", "VG", "MBASE", "GEN_STATUS", "PMAX",
               "PMIN", "PC1", "PC2", "PC1MIN", "PC1MAX", "PC2MIN", "PC2MAX", "RAMP_AGC",
               "RAMP_10", "RAMP_30", "RAMP_Q", "APF")
BRANCH_COLUMNS = ("F_BUS", "T_BUS", "BR_R", "BR_X", "BR_B", "RATE_A", "RATE_B", "RATE_C",
                  "TAP", "SHIFT", "BR_STATUS", "ANGMIN", "ANGMAX")
REQUIRED = {
    "bus.csv": BUS_COLUMNS,
    "gen.csv": GEN_COLUMNS[:10],
    "branch.csv": BRANCH_COLUMNS[:11],
}

PQ, PV, REF, ISOLATED = 1, 2, 3, 4  # MATPOWER bus types


MATPOWER_SUFFIX = ".m"
RAW_SUFFIX = ".raw"


@dataclass(frozen=True)
class CaseSpec:
    """Where a case is: path = a CSV-table directory, a MATPOWER .m file or a PSS/E .raw
    file; dyr = the raw case's PSS/E dynamics file (its models checked here);
    drop_unsupported: leave unsupported records out with a warning instead of refusing."""

    path: str
    dyr: str | None = None
    drop_unsupported: bool = False

    @property
    def kind(self) -> str:
        suffix = Path(self.path).suffix.lower()
        return {MATPOWER_SUFFIX: "matpower", RAW_SUFFIX: "raw"}.get(suffix, "csv")

    def __str__(self) -> str:
        return self.path


@dataclass
class Case:
    """Network data in MATPOWER units; columns addressed by MATPOWER name."""

    name: str
    base_mva: float
    bus: dict[str, np.ndarray]
    gen: dict[str, np.ndarray]
    branch: dict[str, np.ndarray]
    source: str = ""
    path: Path | None = None
    notes: list[str] = field(default_factory=list)  # what the reader ignored or changed
    bus_index: dict[int, int] = field(default_factory=dict)  # bus number -> row

    def __post_init__(self) -> None:
        numbers = self.bus["BUS_I"].astype(int)
        self.bus_index = {int(b): i for i, b in enumerate(numbers)}
        if len(self.bus_index) != len(numbers):
            raise CaseError(f"case {self.name}: duplicate bus numbers in the bus table "
                            "(bus.csv)")
        for table, cols in (("gen.csv", ("GEN_BUS",)), ("branch.csv", ("F_BUS", "T_BUS"))):
            data = self.gen if table == "gen.csv" else self.branch
            for col in cols:
                missing = set(data[col].astype(int).tolist()) - set(self.bus_index)
                if missing:
                    raise CaseError(f"case {self.name}: the {table[:-4]} table ({table}) "
                                    f"{col} names buses {sorted(missing)} that are not in "
                                    "the bus table (bus.csv)")

    @property
    def n_bus(self) -> int:
        return len(self.bus["BUS_I"])

    @property
    def n_gen(self) -> int:
        return len(self.gen["GEN_BUS"])

    @property
    def n_branch(self) -> int:
        return len(self.branch["F_BUS"])

    @property
    def bus_numbers(self) -> np.ndarray:
        return self.bus["BUS_I"].astype(int)

    def bus_rows(self, numbers: np.ndarray) -> np.ndarray:
        """Row indices of the given bus numbers."""
        return np.array([self.bus_index[int(b)] for b in np.atleast_1d(numbers)], dtype=int)

    def has_bus(self, number: int) -> bool:
        return int(number) in self.bus_index

    def find_branches(self, bus_a: int, bus_b: int) -> np.ndarray:
        """Rows of the branches joining two buses (either direction)."""
        f = self.branch["F_BUS"].astype(int)
        t = self.branch["T_BUS"].astype(int)
        return np.flatnonzero(((f == bus_a) & (t == bus_b)) | ((f == bus_b) & (t == bus_a)))

    def with_load_scale(self, scale: float) -> Case:
        """A copy with every bus's load (PD, QD) and every unit's dispatch (PG) times scale:
        the same grid at another loading (its power flow to be solved again; the slack unit
        takes the change in losses)."""
        out = self.copy()
        for col in ("PD", "QD"):
            out.bus[col] = out.bus[col] * scale
        out.gen["PG"] = out.gen["PG"] * scale
        return out

    def copy(self) -> Case:
        return Case(self.name, self.base_mva, {k: v.copy() for k, v in self.bus.items()},
                    {k: v.copy() for k, v in self.gen.items()},
                    {k: v.copy() for k, v in self.branch.items()}, self.source, self.path,
                    list(self.notes))


def _find(value: str | Path, what: str) -> Path:
    p = Path(value)
    if p.exists():
        return p
    candidate = config_dir() / str(value)
    if candidate.exists():
        return candidate
    raise CaseError(f"{what} '{value}': no such file or directory (looked at {p} and "
                    f"{candidate})")


def resolve_case(case: str | Path | CaseSpec) -> CaseSpec:
    """The CaseSpec of a case name (config/<name>/), a directory, a .m or .raw file path,
    or a CaseSpec (its paths looked up the same way)."""
    spec = case if isinstance(case, CaseSpec) else CaseSpec(os.fspath(case))
    path = _find(spec.path, "case")
    if path.is_file() and path.suffix.lower() not in (MATPOWER_SUFFIX, RAW_SUFFIX):
        raise CaseError(f"case '{path}': a case file is a MATPOWER .m or a PSS/E .raw file "
                        f"(or a directory of CSV tables), not '{path.suffix}'")
    dyr = None
    if spec.dyr is not None:
        if path.suffix.lower() != RAW_SUFFIX:
            raise CaseError(f"case '{path}': a dyr file goes with a PSS/E .raw case")
        dyr = str(_find(spec.dyr, "dyr"))
    return CaseSpec(str(path), dyr, spec.drop_unsupported)


def resolve_case_dir(case: str | Path | CaseSpec) -> Path:
    """The case's directory of CSV tables, or its .m / .raw file."""
    return Path(resolve_case(case).path)


def _read_table(path: Path, required: tuple[str, ...]) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise CaseError(f"{path}: missing")
    with path.open(newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise CaseError(f"{path}: empty")
    header = [h.strip().upper() for h in rows[0]]
    absent = [c for c in required if c not in header]
    if absent:
        raise CaseError(f"{path}: missing column(s) {absent}; expected MATPOWER names {required}")
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], dtype=float)
    except ValueError as exc:
        raise CaseError(f"{path}: non-numeric value ({exc})") from exc
    data = data.reshape(len(rows) - 1, len(header))
    return {h: data[:, i].copy() for i, h in enumerate(header)}


def load_case(case: str | Path | CaseSpec) -> Case:
    """Load a case: a name under config/, a directory of CSV tables, a MATPOWER .m file, a
    PSS/E .raw file or a CaseSpec (CaseError, with file and line, when it cannot be read)."""
    spec = resolve_case(case)
    path = Path(spec.path)
    if spec.kind == "csv":
        return _load_case_dir(path)
    if spec.kind == "matpower":
        tables = read_matpower(path, spec.drop_unsupported)
    else:
        tables = read_raw(path, spec.drop_unsupported)
    if spec.dyr is not None:
        tables.notes += check_dyr(Path(spec.dyr), spec.drop_unsupported)
    return _from_tables(tables, path)


def _from_tables(t: CaseTables, path: Path) -> Case:
    def columns(data: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
        data = np.asarray(data, dtype=float).reshape(len(data), -1)
        return {n: data[:, i].copy() for i, n in enumerate(names[:data.shape[1]])}

    return Case(name=t.name, base_mva=float(t.base_mva), bus=columns(t.bus, BUS_COLUMNS),
                gen=columns(t.gen, GEN_COLUMNS), branch=columns(t.branch, BRANCH_COLUMNS),
                source=t.source, path=path, notes=list(t.notes))


def _load_case_dir(d: Path) -> Case:
    """A directory of CSV tables."""
    meta_path = d / "case.yaml"
    meta = read_yaml(meta_path) if meta_path.is_file() else {}
    meta = meta or {}
    tables = {name: _read_table(d / name, cols) for name, cols in REQUIRED.items()}
    gen = tables["gen.csv"]
    if "MBASE" not in gen:
        gen["MBASE"] = np.full(len(gen["GEN_BUS"]), 100.0)
    return Case(
        name=str(meta.get("name", d.name)),
        base_mva=float(meta.get("base_mva", 100.0)),
        bus=tables["bus.csv"],
        gen=gen,
        branch=tables["branch.csv"],
        source=str(meta.get("source", "")),
        path=d,
    )


def _write_table(path: Path, columns: tuple[str, ...], data: np.ndarray) -> None:
    data = np.atleast_2d(np.asarray(data, dtype=float))
    ncol = min(data.shape[1], len(columns))
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(columns[:ncol])
        for row in data[:, :ncol]:
            w.writerow([f"{v:.10g}" for v in row])


def write_case_dir(out: Path, *, base_mva: float, bus: np.ndarray, gen: np.ndarray,
                   branch: np.ndarray, name: str, source: str) -> None:
    """Write MATPOWER matrices as a case directory (used by scripts and tests)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "case.yaml").write_text(yaml.safe_dump(
        {"name": name, "base_mva": float(base_mva), "source": source}, sort_keys=False))
    _write_table(out / "bus.csv", BUS_COLUMNS, bus)
    _write_table(out / "gen.csv", GEN_COLUMNS, gen)
    _write_table(out / "branch.csv", BRANCH_COLUMNS, branch)
