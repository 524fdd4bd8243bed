"""Machine and exciter dynamic data (config/<name>.yaml), converted to the system base once.

File layout (see config/case118_dynamics.yaml):
  machine_types: {name: {xd, xq, xd_p, xq_p, Td0_p, Tq0_p, H, [D]}}   machine base
  exciter_sets:  {DC1C|AC4C: {set_name: {IEEE 421.5 parameter names: value}}}
  units: [{gen: row, bus, mva, [type], xd, xq, xd_p, xq_p, Td0_p, Tq0_p, H, D,
           exciter: DC1C|AC4C|none, exciter_set: name}]
Values given on a unit override those of its `type`. Reactances in pu and H (MW*s/MVA), D
(pu/pu) on the unit's `mva` base; time constants in s.

A PSS/E dyr file (a `.dyr` path, with the raw case it goes with) is read instead by
load_dyr_dynamics: GENROU, GENSAL and GENCLS machines (spm_sim.genrou), IEEEX1, EXDC2,
ESDC2A, EXST1, ESST3A and SEXS exciters (spm_sim.exciters, as ANDES defines them), TGOV1 and
IEEEG1 governors (spm_sim.governors) and IEEEST, ST2CUT stabilizers (spm_sim.stabilizers),
their parameters mapped as ANDES's dyr reader maps them (andes/io/psse-dyr.yaml: x''_q =
x''_d, r_a = the raw generator's ZSORCE R, M = 2H, everything from MBASE to the system base;
a GENSAL as its own model, not as ANDES's GENROU stand-in: spm_sim.genrou). Any other model
in the file is refused, naming model, file and line, or (with the case's drop_unsupported)
left out with a warning listing it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

import numpy as np
import yaml

from spm_sim.case import Case, CaseSpec, load_case, resolve_case
from spm_sim.case_io import CaseFileError, Unsupported, settle_unsupported
from spm_sim.exciters import make_exciter_bank
from spm_sim.genrou import GenrouParams
from spm_sim.governors import IEEEG1_FIELDS, TGOV1_FIELDS, Ieeeg1Params, Tgov1Params
from spm_sim.paths import config_dir, read_yaml
from spm_sim.psse_dyr import SIMULATED, read_dyr
from spm_sim.psse_raw import generator_sources
from spm_sim.stabilizers import FIELDS as STABILIZER_FIELDS
from spm_sim.units import machine_to_system_impedance, machine_to_system_inertia

MACHINE_KEYS = ("xd", "xq", "xd_p", "xq_p", "Td0_p", "Tq0_p", "H", "D")
UNIT_KEYS = {"gen", "bus", "mva", "type", "exciter", "exciter_set", *MACHINE_KEYS}
EXCITER_KINDS = ("DC1C", "AC4C", "none")


class DynamicsError(ValueError):
    """Dynamic data that cannot be used (names the file and the unit)."""


@dataclass(frozen=True)
class MachineParams:
    """One machine's nominal parameters on the system base (what a local controller knows)."""

    x_d: float
    x_q: float
    x_d_p: float
    x_q_p: float
    T_d0_p: float
    T_q0_p: float
    H: float
    D: float
    bus: int
    mva: float = 100.0


@dataclass
class MachineData:
    """All machines' data on the system base, arrays in generator-table order."""

    gen_rows: np.ndarray
    bus: np.ndarray  # case bus numbers
    mva: np.ndarray
    xd: np.ndarray
    xq: np.ndarray
    xd_p: np.ndarray
    xq_p: np.ndarray
    Td0_p: np.ndarray
    Tq0_p: np.ndarray
    H: np.ndarray
    D: np.ndarray
    exciter: list[str]
    exciter_params: list[dict[str, float]]
    unit_type: list[str]
    source: Path | None = None
    genrou: GenrouParams | None = None  # all machines GENROU (from a dyr file)
    governor_units: np.ndarray | None = None  # machine indices with a TGOV1, bank order
    tgov1: Tgov1Params | None = None
    ieeeg1_units: np.ndarray | None = None  # machine indices with an IEEEG1, bank order
    ieeeg1: Ieeeg1Params | None = None
    # stabilizer model -> (machine indices, per unit its dyr parameters and SN_SB = S_n/S_b)
    stabilizers: dict[str, tuple[np.ndarray, list[dict[str, float]]]] | None = None

    def __len__(self) -> int:
        return len(self.bus)

    def params(self, j: int) -> MachineParams:
        return MachineParams(
            x_d=float(self.xd[j]), x_q=float(self.xq[j]), x_d_p=float(self.xd_p[j]),
            x_q_p=float(self.xq_p[j]), T_d0_p=float(self.Td0_p[j]),
            T_q0_p=float(self.Tq0_p[j]), H=float(self.H[j]), D=float(self.D[j]),
            bus=int(self.bus[j]), mva=float(self.mva[j]))


def resolve_dynamics_path(name: str | Path) -> Path:
    p = Path(name)
    if p.is_file():
        return p
    for cand in (config_dir() / f"{name}.yaml", config_dir() / str(name)):
        if cand.is_file():
            return cand
    raise DynamicsError(f"dynamics '{name}': no such file (looked at {p}, "
                        f"{config_dir() / f'{name}.yaml'})")


def _unit_values(path: Path, i: int, unit: dict, types: dict) -> dict:
    where = f"{path}: units[{i}]"
    if not isinstance(unit, dict):
        raise DynamicsError(f"{where}: expected a mapping, got {type(unit).__name__}")
    unknown = set(unit) - UNIT_KEYS
    if unknown:
        raise DynamicsError(f"{where}: unknown key(s) {sorted(unknown)}; allowed "
                            f"{sorted(UNIT_KEYS)}")
    vals: dict = {}
    if "type" in unit:
        if unit["type"] not in types:
            raise DynamicsError(f"{where}: type '{unit['type']}' not in machine_types "
                                f"{sorted(types)}")
        vals.update(types[unit["type"]])
    vals.update(unit)
    vals.setdefault("D", 0.0)
    vals.setdefault("exciter", "none")
    for key in ("gen", "mva", *MACHINE_KEYS):
        if key not in vals:
            raise DynamicsError(f"{where}: missing '{key}'")
        if not isinstance(vals[key], int | float) or isinstance(vals[key], bool):
            raise DynamicsError(f"{where}: '{key}' must be a number, got {vals[key]!r}")
    for key in ("mva", "xd", "xq", "xd_p", "xq_p", "Td0_p", "Tq0_p", "H"):
        if vals[key] <= 0:
            raise DynamicsError(f"{where}: '{key}' must be > 0, got {vals[key]}")
    if not (vals["xd_p"] < vals["xd"] and vals["xq_p"] <= vals["xq"]):
        raise DynamicsError(f"{where}: need xd_p < xd and xq_p <= xq")
    if vals["exciter"] not in EXCITER_KINDS:
        raise DynamicsError(f"{where}: exciter '{vals['exciter']}' not one of {EXCITER_KINDS}")
    return vals


def load_dynamics(name: str | Path, case: Case, drop_unsupported: bool = False
                  ) -> MachineData:
    """Read a dynamics file (YAML, or a PSS/E .dyr for a raw case) for `case` and convert it
    to the system base."""
    path = resolve_dynamics_path(name)
    if path.suffix.lower() == DYR_SUFFIX:
        return load_dyr_dynamics(path, case, drop_unsupported)
    try:
        doc = read_yaml(path) or {}
    except yaml.YAMLError as exc:
        raise DynamicsError(f"{path}: not valid YAML ({exc})") from exc
    types = doc.get("machine_types", {}) or {}
    sets = doc.get("exciter_sets", {}) or {}
    units = doc.get("units")
    if not isinstance(units, list) or not units:
        raise DynamicsError(f"{path}: 'units' must be a non-empty list")
    rows = [_unit_values(path, i, u, types) for i, u in enumerate(units)]
    by_gen = {int(r["gen"]): r for r in rows}
    if len(by_gen) != len(rows):
        raise DynamicsError(f"{path}: a generator row appears twice in units")
    online = np.flatnonzero(case.gen["GEN_STATUS"] > 0)
    missing = sorted(set(online.tolist()) - set(by_gen))
    if missing:
        raise DynamicsError(f"{path}: no unit data for generator rows {missing} of case "
                            f"{case.name}")
    extra = sorted(set(by_gen) - set(range(case.n_gen)))
    if extra:
        raise DynamicsError(f"{path}: units name generator rows {extra} not in case {case.name}")
    ordered = [by_gen[int(g)] for g in online]
    for r in ordered:
        bus = int(case.gen["GEN_BUS"][int(r["gen"])])
        if "bus" in r and int(r["bus"]) != bus:
            raise DynamicsError(f"{path}: unit gen {r['gen']} says bus {r['bus']} but the case "
                                f"puts it at bus {bus}")
    exc_params = []
    for r in ordered:
        if r["exciter"] == "none":
            exc_params.append({})
            continue
        set_name = r.get("exciter_set")
        kind_sets = sets.get(r["exciter"], {}) or {}
        if set_name not in kind_sets:
            raise DynamicsError(f"{path}: unit gen {r['gen']}: exciter_set '{set_name}' not in "
                                f"exciter_sets.{r['exciter']} {sorted(kind_sets)}")
        exc_params.append({k: float(v) for k, v in kind_sets[set_name].items()})

    mva = np.array([float(r["mva"]) for r in ordered])

    def col(key: str) -> np.ndarray:
        return np.array([float(r[key]) for r in ordered])

    def imp(key: str) -> np.ndarray:
        return machine_to_system_impedance(col(key), mva)

    return MachineData(
        gen_rows=online.copy(),
        bus=case.gen["GEN_BUS"][online].astype(int),
        mva=mva,
        xd=imp("xd"), xq=imp("xq"), xd_p=imp("xd_p"), xq_p=imp("xq_p"),
        Td0_p=col("Td0_p"), Tq0_p=col("Tq0_p"),
        H=machine_to_system_inertia(col("H"), mva),
        D=machine_to_system_inertia(col("D"), mva),  # power/speed scales like H
        exciter=[str(r["exciter"]) for r in ordered],
        exciter_params=exc_params,
        unit_type=[str(r.get("type", "")) for r in ordered],
        source=path,
    )


def nominal_params(data: MachineData, j: int, machine_model: str) -> MachineParams:
    """Machine j's (0-based) nominal parameters as the machine model uses them: the classical
    model (constant E' behind x'_d) has no transient saliency, so x'_q = x'_d there."""
    p = data.params(j)
    return replace(p, x_q_p=p.x_d_p) if machine_model == "classical" else p


@cache
def case_machine_data(case: str | CaseSpec, dynamics: str) -> MachineData:
    """The machine data of a case and dynamics file (cached: every controller of a process
    reads its own row from one load)."""
    return load_dynamics(dynamics, load_case(case), resolve_case(case).drop_unsupported)


# ----------------------------------------------------------------------- PSS/E dyr files
DYR_SUFFIX = ".dyr"
# the dyr record's parameter order (PSS/E; ANDES psse-dyr.yaml)
GENROU_FIELDS = ("Td10", "Td20", "Tq10", "Tq20", "H", "D", "xd", "xq", "xd1", "xq1", "xd2",
                 "xl", "S10", "S12")
# IEEEX1 and EXDC2 records in the DC1C bank's names (their Switch ignored, as ANDES does)
DC_EXCITER_FIELDS = ("T_R", "K_A", "T_A", "T_B", "T_C", "V_RMAX", "V_RMIN", "K_E", "T_E",
                     "K_F", "T_F", "Switch", "E_1", "S_E1", "E_2", "S_E2")
EXST1_FIELDS = ("T_R", "V_IMAX", "V_IMIN", "T_C", "T_B", "K_A", "T_A", "V_RMAX", "V_RMIN",
                "K_C", "K_F", "T_F")
# ESST3A and SEXS in their banks' names (spm_sim/exciters/esst3a.py, sexs.py)
ESST3A_FIELDS = ("T_R", "V_IMAX", "V_IMIN", "K_M", "T_C", "T_B", "K_A", "T_A", "V_RMAX",
                 "V_RMIN", "K_G", "K_P", "K_I", "V_BMAX", "K_C", "X_L", "V_GMAX", "THETA_P",
                 "T_M", "V_MMAX", "V_MMIN")
SEXS_FIELDS = ("TA_TB", "T_B", "K", "T_E", "E_MIN", "E_MAX")
GENCLS_FIELDS = ("H", "D")  # x'_d and r_a: the raw generator's ZSORCE (ANDES: xd1 = xs)
# GENSAL: GENROU's without T'_q0 and X'_q (PSS/E; ANDES psse-dyr.yaml's inputs)
GENSAL_FIELDS = ("Td10", "Td20", "Tq20", "H", "D", "xd", "xq", "xd1", "xd2", "xl", "S10",
                 "S12")


def _dyr_numbers(path: Path, rec, names: tuple[str, ...]) -> dict[str, float]:
    if rec.n_params < len(names):
        raise CaseFileError(path, rec.line, f"{rec.model} at bus {rec.bus}: {rec.n_params} "
                            f"parameters, expected {len(names)} ({', '.join(names)})")
    try:
        return {n: float(v) for n, v in zip(names, rec.params, strict=False)}
    except ValueError as exc:
        raise CaseFileError(path, rec.line, f"{rec.model} at bus {rec.bus}: {exc}") from exc


def _check_exciter(path: Path, rec, values: dict[str, float]) -> None:
    """An exciter record's data checked by its bank, the error naming file, line and unit."""
    params = {k: v for k, v in values.items() if k not in ("Switch", "line", "model")}
    try:
        make_exciter_bank(values["model"], [params])
    except ValueError as exc:
        raise CaseFileError(path, rec.line, f"{rec.model} at bus {rec.bus} id {rec.id}: "
                            f"{exc}") from exc


def load_dyr_dynamics(path: Path, case: Case, drop_unsupported: bool = False) -> MachineData:
    """The machines, exciters and governors of a dyr file for its raw case (module
    docstring); every online unit needs a GENROU, GENSAL or GENCLS record."""
    if case.path is None or case.path.suffix.lower() != ".raw":
        raise DynamicsError(f"{path}: a dyr file's machines go with a PSS/E raw case, not "
                            f"{case.path}")
    sources = generator_sources(case.path)
    row_of = {(s.bus, s.id): k for k, s in enumerate(sources)}
    machines: dict[int, dict[str, float]] = {}
    governors: dict[int, dict[str, float]] = {}
    exciters: dict[int, dict[str, float]] = {}
    stabilizers: dict[int, dict[str, float]] = {}
    bad: list[Unsupported] = []
    for rec in read_dyr(path):
        model = rec.model.upper()
        if rec.bus is None or model not in SIMULATED:
            what = (f"dyr model {rec.model} at bus {rec.bus} id {rec.id}" if rec.bus is not None
                    else f"dyr record {rec.model} (not a PSS/E model record: no bus number)")
            bad.append(Unsupported(f"{what} (simulated: {', '.join(SIMULATED)})", path,
                                   rec.line))
            continue
        row = row_of.get((rec.bus, rec.id.strip("'")))
        if row is None:
            raise CaseFileError(path, rec.line, f"{model} at bus {rec.bus} id {rec.id}: no "
                                f"such generator in {case.path}")
        table, fields = {"GENROU": (machines, GENROU_FIELDS),
                         "GENSAL": (machines, GENSAL_FIELDS),
                         "GENCLS": (machines, GENCLS_FIELDS),
                         "TGOV1": (governors, TGOV1_FIELDS),
                         "IEEEG1": (governors, IEEEG1_FIELDS),
                         "IEEEST": (stabilizers, STABILIZER_FIELDS["IEEEST"]),
                         "ST2CUT": (stabilizers, STABILIZER_FIELDS["ST2CUT"]),
                         "EXST1": (exciters, EXST1_FIELDS),
                         "ESST3A": (exciters, ESST3A_FIELDS),
                         "SEXS": (exciters, SEXS_FIELDS)}.get(model,
                                                                (exciters, DC_EXCITER_FIELDS))
        if model == "IEEEG1":
            rec = _single_shaft(path, rec)
        if row in table:
            raise CaseFileError(path, rec.line, f"a second {table[row]['model']} for the "
                                f"unit at bus {rec.bus} id {rec.id} ({model})")
        table[row] = _dyr_numbers(path, rec, fields) | {"line": rec.line, "model": model}
        if table is exciters:
            _check_exciter(path, rec, table[row])
    settle_unsupported(bad, drop_unsupported, "Use 'case: {raw: FILE, dyr: FILE, "
                       "drop_unsupported: true}' to run without them.")
    online = np.flatnonzero(case.gen["GEN_STATUS"] > 0)
    missing = [int(g) for g in online if int(g) not in machines]
    if missing:
        raise DynamicsError(f"{path}: no GENROU, GENSAL or GENCLS record for the unit(s) at "
                            f"bus(es) {[sources[g].bus for g in missing]}")
    on_classical = sorted(g for g in exciters if machines.get(g, {}).get("model") == "GENCLS")
    if on_classical:
        raise DynamicsError(f"{path}: exciter at line(s) "
                            f"{[exciters[g]['line'] for g in on_classical]}"
                            " on a GENCLS unit (a constant E': no field to drive)")
    orphans = sorted((set(governors) | set(exciters) | set(stabilizers)) - set(machines))
    if orphans:
        lines = [(governors.get(g) or exciters.get(g) or stabilizers[g])["line"]
                 for g in orphans]
        raise DynamicsError(f"{path}: governor, exciter or stabilizer at line(s) {lines} for "
                            "a unit without a machine record")
    _settle_stabilizers_without_exciter(path, stabilizers, exciters, sources,
                                        drop_unsupported)
    rows = [int(g) for g in online]
    mva = np.array([sources[g].mbase for g in rows])
    to_sys = case.base_mva / mva  # impedances; powers scale by its inverse

    classical = np.array([machines[g]["model"] == "GENCLS" for g in rows])
    zx = np.array([sources[g].zx for g in rows])
    for g in rows:  # a GENCLS as GENROU's classical unit (spm_sim.genrou)
        if machines[g]["model"] == "GENCLS":
            x = sources[g].zx
            machines[g].update(xd=x, xq=x, xd1=x, xq1=x, xd2=x, xl=0.0, Td10=1.0, Tq10=1.0,
                               Td20=1.0, Tq20=1.0, S10=0.0, S12=0.0)
        elif machines[g]["model"] == "GENSAL":  # GENROU's salient-pole unit (spm_sim.genrou)
            machines[g].update(xq1=machines[g]["xq"], Tq10=np.inf)
    if np.any(classical & ~(zx > 0.0)):
        raise DynamicsError(f"{path}: a GENCLS unit's ZSORCE X (its x'_d) must be > 0")

    def col(key: str) -> np.ndarray:
        return np.array([machines[g][key] for g in rows])

    gr = GenrouParams(
        xd=col("xd") * to_sys, xq=col("xq") * to_sys, xd1=col("xd1") * to_sys,
        xq1=col("xq1") * to_sys, xd2=col("xd2") * to_sys, xl=col("xl") * to_sys,
        ra=np.array([sources[g].zr for g in rows]) * to_sys,
        Td10=col("Td10"), Tq10=col("Tq10"), Td20=col("Td20"), Tq20=col("Tq20"),
        S10=col("S10"), S12=col("S12"), H=col("H") / to_sys, D=col("D") / to_sys,
        classical=classical,
        salient=np.array([machines[g]["model"] == "GENSAL" for g in rows]))
    tgov1, gov_units, ieeeg1, g1_units = _governor_params(path, rows, governors, sources,
                                                          to_sys)
    exc = [exciters.get(g) for g in rows]
    return MachineData(
        gen_rows=online.copy(), bus=case.gen["GEN_BUS"][online].astype(int), mva=mva,
        xd=gr.xd, xq=gr.xq, xd_p=gr.xd1, xq_p=gr.xq1, Td0_p=gr.Td10, Tq0_p=gr.Tq10,
        H=gr.H, D=gr.D, exciter=[e["model"] if e else "none" for e in exc],
        exciter_params=[{k: v for k, v in e.items() if k not in ("Switch", "line", "model")}
                        if e else {} for e in exc],
        unit_type=[machines[g]["model"] for g in rows], source=path, genrou=gr,
        governor_units=gov_units,
        tgov1=tgov1, ieeeg1_units=g1_units, ieeeg1=ieeeg1,
        stabilizers=_stabilizer_table(rows, stabilizers, sources, to_sys))


def _unit_name(rec_or_src, line: int | None = None, path: Path | None = None) -> str:
    where = f" ({path}:{line})" if path is not None else ""
    return f"at bus {rec_or_src.bus} id {str(rec_or_src.id).strip().strip(chr(39))}{where}"


def _single_shaft(path: Path, rec):
    """An IEEEG1 record with its second machine (BUS2, ID2) checked absent and ID2 as the
    number 0; the double-shaft form is not modelled (spm_sim.governors.Ieeeg1Bank)."""
    if rec.n_params < 2:
        return rec
    try:
        bus2 = int(float(rec.params[0]))
    except ValueError as exc:
        raise CaseFileError(path, rec.line, f"IEEEG1 at bus {rec.bus}: BUS2 {exc}") from exc
    if bus2 != 0:
        raise DynamicsError(f"{path}:{rec.line}: IEEEG1 {_unit_name(rec)}: a second machine "
                            f"(BUS2 = {bus2}, the double-shaft form) is not modelled")
    return replace(rec, params=(rec.params[0], "0", *rec.params[2:]))


def _settle_stabilizers_without_exciter(path: Path, stabilizers: dict, exciters: dict,
                                        sources, drop: bool) -> None:
    """A stabilizer acts through its unit's exciter: without a simulated one it is refused,
    or left out with drop_unsupported (ANDES needs the exciter as well)."""
    alone = sorted(set(stabilizers) - set(exciters))
    bad = [Unsupported(f"dyr model {stabilizers[g]['model']} {_unit_name(sources[g])}: its "
                       "unit has no simulated exciter", path, int(stabilizers[g]["line"]))
           for g in alone]
    for g in alone:
        del stabilizers[g]
    settle_unsupported(bad, drop, "Use 'case: {raw: FILE, dyr: FILE, drop_unsupported: true}' "
                       "to run without them.")


def _governor_params(path: Path, rows: list[int], governors: dict, sources, to_sys
                     ) -> tuple[Tgov1Params | None, np.ndarray, Ieeeg1Params | None,
                                np.ndarray]:
    """TGOV1 and IEEEG1 data on the system base, with their machine indices."""
    def units_of(model: str) -> np.ndarray:
        return np.array([j for j, g in enumerate(rows)
                         if governors.get(g, {}).get("model") == model], dtype=int)

    def cols(units: np.ndarray):
        gd = [governors[rows[j]] for j in units]
        return lambda key: np.array([d[key] for d in gd])
    tgov1 = ieeeg1 = None
    t_units, g_units = units_of("TGOV1"), units_of("IEEEG1")
    if len(t_units):
        k, gcol = to_sys[t_units], cols(t_units)
        tgov1 = Tgov1Params(R=gcol("R") * k, T1=gcol("T1"), VMAX=gcol("VMAX") / k,
                            VMIN=gcol("VMIN") / k, T2=gcol("T2"), T3=gcol("T3"),
                            Dt=gcol("Dt") / k)
    if len(g_units):
        k, gcol = to_sys[g_units], cols(g_units)
        same = {n: gcol(n) for n in ("T1", "T2", "T3", "UO", "UC", "T4", "T5", "T6", "T7",
                                     "K1", "K2", "K3", "K4", "K5", "K6", "K7", "K8")}
        names = tuple(_unit_name(sources[rows[j]], int(governors[rows[j]]["line"]), path)
                      for j in g_units)
        ieeeg1 = Ieeeg1Params(K=gcol("K") / k, PMAX=gcol("PMAX") / k, PMIN=gcol("PMIN") / k,
                              units=names, **same)
    # the two banks' units in machine order (the plant takes one group per bank)
    return tgov1, t_units, ieeeg1, g_units


def _stabilizer_table(rows: list[int], stabilizers: dict, sources, to_sys
                      ) -> dict[str, tuple[np.ndarray, list[dict[str, float]]]]:
    """Stabilizer model -> (machine indices, per unit its parameters, SN_SB and NAME)."""
    out: dict[str, tuple[np.ndarray, list[dict[str, float]]]] = {}
    for model in STABILIZER_FIELDS:
        units = np.array([j for j, g in enumerate(rows)
                          if stabilizers.get(g, {}).get("model") == model], dtype=int)
        if len(units):
            out[model] = (units, [
                {k: v for k, v in stabilizers[rows[j]].items() if k not in ("model",)}
                | {"SN_SB": 1.0 / float(to_sys[j])} for j in units])
    return out
