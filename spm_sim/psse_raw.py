"""Reader of PSS/E power-flow raw files, versions 32 and 33, into MATPOWER matrices.

Record layouts and conversions as the PSS/E 33 Program Operation Manual (POM), "Power Flow
Raw Data File Contents", gives them (v32 has the same fields for the records read here);
conversions to the MATPOWER branch model as MATPOWER's psse2mpc (psse_convert_xfmr) does:
  bus              -> bus row (IDE is MATPOWER's BUS_TYPE: 1 PQ, 2 PV, 3 ref, 4 isolated)
  load             -> PD, QD of its bus (in service only); the constant-admittance part
                      YP, YQ becomes a bus shunt (GS += YP, BS += YQ: PSS/E enters YQ
                      negative for an inductive load); the constant-current part IP, IQ is
                      taken as constant power at the bus's VM of the file (as ANDES does;
                      a note lists the buses)
  fixed shunt      -> GS, BS of its bus
  generator        -> gen row (PG, QG, QT, QB, VS, MBASE, STAT, PT, PB); it regulates its own
                      bus (remote regulation IREG is not modelled, as in MATPOWER and ANDES);
                      ZR, ZX, RT, XT, GTAP (dynamics and short-circuit data) are not used
  non-transformer branch -> branch row; line-end shunts GI, BI, GJ, BJ join the bus shunts
  2-winding transformer  -> branch row: tap = WINDV1/WINDV2 with CW = 1, 2, 3; shift ANG1;
                      R, X with CZ = 1, 2, 3 to the system base (winding base kV NOMV1,
                      the bus base kV where NOMV1 = 0); magnetizing admittance (CM = 1 or 2)
                      a shunt at the winding-1 bus
  3-winding transformer  -> a star-point bus (number 10^ceil(log10(max bus + 1)) + k, VM,
                      VA = VMSTAR, ANSTAR) and three branches winding-bus -> star point
  switched shunt   -> a fixed shunt of its initial value BINIT (no switching)
Shunts that join the bus shunts (line ends, magnetizing) stay connected when a scenario event
switches the branch out: a note names them. Ignored with a note (nothing in a power flow
without interchange control uses them): case identification lines, area, zone, owner,
inter-area transfer and multi-section line grouping data. Unsupported records (refused, or
dropped with drop_unsupported): two-terminal, VSC and multi-terminal dc lines, impedance
correction tables, FACTS devices, GNE devices, induction machines, wind machines at a fixed
Q (WMOD 3), a change case (IC = 1). A wind machine with WMOD 1 or 2 holds its voltage like
any unit (its power-factor limits WPF are not applied: Q limits are not enforced).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spm_sim.case_io import CaseFileError, CaseTables, Unsupported, settle_unsupported

VERSIONS = (32, 33)
SECTIONS = ("bus", "load", "fixed shunt", "generator", "branch", "transformer", "area",
            "two-terminal dc line", "VSC dc line", "impedance correction table",
            "multi-terminal dc line", "multi-section line", "zone", "inter-area transfer",
            "owner", "FACTS device", "switched shunt", "GNE device", "induction machine")
IGNORED = ("area", "zone", "inter-area transfer", "owner", "multi-section line")
UNSUPPORTED_SECTIONS = ("two-terminal dc line", "VSC dc line", "impedance correction table",
                        "multi-terminal dc line", "FACTS device", "GNE device",
                        "induction machine")
# lines per record where fixed (else the section's lines are reported together)
RECORD_LINES = {"two-terminal dc line": 3, "VSC dc line": 3, "FACTS device": 1,
                "induction machine": 1, "impedance correction table": 1}


def _split(text: str, path: Path, line: int) -> list[str | None]:
    """The fields of one record line: separated by commas (an empty field is None, PSS/E's
    default) or blanks; single-quoted strings kept whole; a '/' outside quotes ends the data."""
    fields: list[str | None] = []
    piece: list[str] = []
    tokens: list[str] = []
    quote = False
    for ch in text + ",":
        if quote:
            if ch == "'":
                quote = False
                tokens.append("'" + "".join(piece))
                piece = []
            else:
                piece.append(ch)
        elif ch == "'":
            quote = True
        elif ch in ", \t/":
            if piece:
                tokens.append("".join(piece))
                piece = []
            if ch == ",":
                fields += tokens if tokens else [None]
                tokens = []
            elif ch == "/":
                fields += tokens
                tokens = []
                break
        else:
            piece.append(ch)
    if quote:
        raise CaseFileError(path, line, "a quoted string is never closed")
    return fields


class _Record:
    """One record's fields, read with PSS/E defaults; errors name file and line."""

    def __init__(self, path: Path, line: int, fields: list[str | None], what: str) -> None:
        self.path, self.line, self.fields, self.what = path, line, fields, what

    def num(self, i: int, default: float | None = None, name: str = "") -> float:
        v = self.fields[i] if i < len(self.fields) else None
        if v is None:
            if default is None:
                raise CaseFileError(self.path, self.line, f"{self.what} record: field "
                                    f"{i + 1} ({name}) is missing")
            return default
        try:
            x = float(v.lstrip("'"))
        except ValueError:
            raise CaseFileError(self.path, self.line, f"{self.what} record: field {i + 1} "
                                f"({name}) is {v!r}, not a number") from None
        if not math.isfinite(x):
            raise CaseFileError(self.path, self.line, f"{self.what} record: field {i + 1} "
                                f"({name}) is {v!r}")
        return x

    def int(self, i: int, default: int | None = None, name: str = "") -> int:
        x = self.num(i, None if default is None else float(default), name)
        if x != int(x):
            raise CaseFileError(self.path, self.line, f"{self.what} record: field {i + 1} "
                                f"({name}) is {x}, not an integer")
        return int(x)


def _sections(path: Path, lines: list[str]) -> tuple[list[str], dict[str, list[tuple[int, str]]]]:
    """Header fields and each section's (line number, text) lines."""
    if len(lines) < 3:
        raise CaseFileError(path, None, "a PSS/E raw file starts with three header lines")
    header = [f for f in _split(lines[0], path, 1) if f is not None]
    sections: dict[str, list[tuple[int, str]]] = {s: [] for s in SECTIONS}
    k = 0
    follow = 0  # lines still to come of a multi-line transformer record
    for n, text in enumerate(lines[3:], start=4):
        stripped = text.strip()
        if not stripped:
            continue
        if follow:  # a transformer's lines 2-5 may start with '0' (R1-2 = 0)
            sections["transformer"].append((n, stripped))
            follow -= 1
            continue
        if stripped.upper().startswith("Q") and (len(stripped) == 1 or not
                                                 stripped[1].isalnum()):
            break
        if k >= len(SECTIONS):
            raise CaseFileError(path, n, f"data after the last section ({SECTIONS[-1]}) of a "
                                "v32/v33 raw file and no 'Q' line ending it")
        first = _split(stripped, path, n)
        if first and first[0] is not None and first[0].strip() == "0":
            k += 1  # '0 / End of ... data'
            continue
        sections[SECTIONS[k]].append((n, stripped))
        if SECTIONS[k] == "transformer":
            follow = 4 if len(first) > 2 and not _is_zero(first[2]) else 3
    return header, sections


def _is_zero(tok: str | None) -> bool:
    try:
        return tok is None or float(tok) == 0.0
    except ValueError:
        return False


def _records(path: Path, section: str, rows: list[tuple[int, str]]) -> list[_Record]:
    return [_Record(path, n, _split(t, path, n), section) for n, t in rows]


def read_raw(path: Path | str, drop_unsupported: bool = False) -> CaseTables:
    """The case in a PSS/E v32/v33 raw file (CaseFileError / UnsupportedRecordError)."""
    path = Path(path)
    try:
        lines = path.read_text(errors="strict").replace("\r\n", "\n").split("\n")
    except (OSError, UnicodeDecodeError) as exc:
        raise CaseFileError(path, None, f"cannot read the file ({exc})") from exc
    header, sec = _sections(path, lines)
    head = _Record(path, 1, header, "case identification")
    ic = head.int(0, 0, "IC")
    sbase = head.num(1, 100.0, "SBASE")
    rev = head.int(2, 0, "REV") if len(header) > 2 else 0
    if rev not in VERSIONS:
        raise CaseFileError(path, 1, f"PSS/E raw version {rev or 'not given (REV)'}: this "
                            f"reader reads versions {', '.join(map(str, VERSIONS))}")
    if not sbase > 0:
        raise CaseFileError(path, 1, f"SBASE must be positive, got {sbase}")
    notes = [f"PSS/E raw v{rev}, SBASE {sbase:g} MVA: {lines[1].strip()[:60]!r}"]
    unsupported: list[Unsupported] = []
    if ic == 1:
        unsupported.append(Unsupported("change case (IC = 1): adds to a case not given",
                                       path, 1))

    # ---- buses
    buses: dict[int, list[float]] = {}
    for r in _records(path, "bus", sec["bus"]):
        i = r.int(0, name="I")
        if i in buses:
            raise CaseFileError(path, r.line, f"bus {i} is given twice")
        ide = r.int(3, 1, "IDE")
        if ide not in (1, 2, 3, 4):
            raise CaseFileError(path, r.line, f"bus {i}: IDE {ide} is not 1, 2, 3 or 4")
        vmax = r.num(9, 1.1, "NVHI") if rev == 33 else 1.1
        vmin = r.num(10, 0.9, "NVLO") if rev == 33 else 0.9
        buses[i] = [i, ide, 0.0, 0.0, 0.0, 0.0, r.int(4, 1, "AREA"), r.num(7, 1.0, "VM"),
                    r.num(8, 0.0, "VA"), r.num(2, 0.0, "BASKV"), r.int(5, 1, "ZONE"), vmax, vmin]
    if not buses:
        raise CaseFileError(path, None, "no bus data")

    def bus_of(r: _Record, i: int, name: str) -> list[float]:
        b = abs(r.int(i, name=name))
        if b not in buses:
            raise CaseFileError(path, r.line, f"{r.what} record: {name} = {b} is not a bus of "
                                "the bus data")
        return buses[b]

    # ---- loads, shunts
    current_loads = []
    for r in _records(path, "load", sec["load"]):
        b = bus_of(r, 0, "I")
        if r.int(2, 1, "STATUS") == 0:
            continue
        ip, iq = r.num(7, 0.0, "IP"), r.num(8, 0.0, "IQ")
        b[2] += r.num(5, 0.0, "PL") + ip * b[7]
        b[3] += r.num(6, 0.0, "QL") + iq * b[7]
        b[4] += r.num(9, 0.0, "YP")
        b[5] += r.num(10, 0.0, "YQ")
        if ip or iq:
            current_loads.append(int(b[0]))
    if current_loads:
        notes.append(f"constant-current load parts (IP, IQ) taken as constant power at the "
                     f"file's VM at buses {sorted(set(current_loads))}")
    for r in _records(path, "fixed shunt", sec["fixed shunt"]):
        b = bus_of(r, 0, "I")
        if r.int(2, 1, "STATUS") != 0:
            b[4] += r.num(3, 0.0, "GL")
            b[5] += r.num(4, 0.0, "BL")
    n_sw = 0
    for r in _records(path, "switched shunt", sec["switched shunt"]):
        b = bus_of(r, 0, "I")
        if r.int(3, 1, "STAT") != 0:
            b[5] += r.num(9, 0.0, "BINIT")
            n_sw += 1
    if n_sw:
        notes.append(f"{n_sw} switched shunt(s) held fixed at their initial value BINIT")

    # ---- generators
    gens = []
    remote = []
    for r in _records(path, "generator", sec["generator"]):
        b = bus_of(r, 0, "I")
        ireg = r.int(7, 0, "IREG")
        if ireg not in (0, int(b[0])):
            remote.append(int(b[0]))
        wmod = r.int(26, 0, "WMOD")
        if wmod == 3:
            unsupported.append(Unsupported(f"generator at bus {int(b[0])} with WMOD 3 "
                                           "(wind machine at a fixed Q, not holding a voltage)",
                                           path, r.line))
            continue
        row = [b[0], r.num(2, 0.0, "PG"), r.num(3, 0.0, "QG"), r.num(4, 9999.0, "QT"),
               r.num(5, -9999.0, "QB"), r.num(6, 1.0, "VS"), r.num(8, sbase, "MBASE"),
               r.int(14, 1, "STAT"), r.num(16, 9999.0, "PT"), r.num(17, -9999.0, "PB")]
        gens.append(row + [0.0] * 11)
    if remote:
        notes.append(f"remote voltage regulation (IREG) not modelled: the units at buses "
                     f"{sorted(set(remote))} hold their own bus at VS")

    # ---- branches
    branches = []
    end_shunts = []
    for r in _records(path, "branch", sec["branch"]):
        f, t = bus_of(r, 0, "I"), bus_of(r, 1, "J")
        st = r.int(13, 1, "ST")
        branches.append([f[0], t[0], r.num(3, 0.0, "R"), r.num(4, name="X"), r.num(5, 0.0, "B"),
                         r.num(6, 0.0, "RATEA"), r.num(7, 0.0, "RATEB"), r.num(8, 0.0, "RATEC"),
                         0.0, 0.0, float(st != 0), -360.0, 360.0])
        gi, bi, gj, bj = (r.num(k, 0.0, n) for k, n in zip(range(9, 13), ("GI", "BI", "GJ",
                                                                            "BJ"), strict=True))
        if st != 0 and (gi or bi or gj or bj):
            f[4] += gi * sbase
            f[5] += bi * sbase
            t[4] += gj * sbase
            t[5] += bj * sbase
            end_shunts.append(f"{int(f[0])}-{int(t[0])}")
    if end_shunts:
        notes.append(f"line-end shunts (GI, BI, GJ, BJ) added to the bus shunts of branches "
                     f"{end_shunts} (they stay when the branch is switched out)")

    xf_rows, mags = _transformers(path, sec["transformer"], buses, sbase)
    branches += xf_rows
    if mags:
        notes.append(f"transformer magnetizing admittances added to the bus shunts of the "
                     f"winding-1 buses of {mags} (they stay when the transformer is switched "
                     "out)")

    # ---- the other sections
    for name in IGNORED:
        if sec[name]:
            notes.append(f"{name} data ({len(sec[name])} lines from {path.name}:"
                         f"{sec[name][0][0]}) ignored")
    for name in UNSUPPORTED_SECTIONS:
        rows = sec[name]
        per = RECORD_LINES.get(name)
        if per:
            unsupported += [Unsupported(f"{name} record", path, n) for n, _ in rows[::per]]
        elif rows:
            unsupported.append(Unsupported(f"{name} data ({len(rows)} lines)", path,
                                           rows[0][0]))
    notes += settle_unsupported(unsupported, drop_unsupported,
                                "Remove them, or read with drop_unsupported (a scenario's "
                                "'case: {raw: FILE, drop_unsupported: true}').")
    if not any(b[1] == 3 for b in buses.values()):
        raise CaseFileError(path, None, "no swing bus (IDE = 3) in the bus data")
    bus = np.array(list(buses.values()), dtype=float)
    order = Counter(bus[:, 1].astype(int).tolist())
    notes.append(f"{len(bus)} buses ({order[3]} swing, {order[2]} PV, {order[1]} PQ, "
                 f"{order[4]} isolated), {len(gens)} generators, {len(branches)} branches")
    return CaseTables(name=path.stem, base_mva=sbase, bus=bus,
                      gen=np.array(gens, dtype=float).reshape(len(gens), 21),
                      branch=np.array(branches, dtype=float).reshape(len(branches), 13),
                      source=f"PSS/E raw v{rev} file {path.name}", notes=notes)


def _winding(r: _Record, cw: int, base_kv: float, k: int) -> tuple[float, float, float]:
    """(tap in pu of the bus base kV, winding base kV, shift deg) of winding line r."""
    nomv = r.num(1, 0.0, f"NOMV{k}") or base_kv
    default = base_kv if cw == 2 else 1.0
    windv = r.num(0, default, f"WINDV{k}")
    if cw == 2:
        tap = windv / base_kv if base_kv else windv
    elif cw == 3:
        tap = windv * nomv / base_kv if base_kv else windv
    else:
        tap = windv
    return tap, nomv, r.num(2, 0.0, f"ANG{k}")


def _impedance(r: _Record, i: int, cz: int, sbase: float, nomv: float, base_kv: float,
               k: str) -> complex:
    """R + jX of a winding pair in pu on the system base and the bus base kV."""
    rr, xx = r.num(i, 0.0, f"R{k}"), r.num(i + 1, name=f"X{k}")
    if cz == 1:
        return complex(rr, xx)
    sw = r.num(i + 2, sbase, f"SBASE{k}")
    if not sw > 0:
        raise CaseFileError(r.path, r.line, f"transformer: SBASE{k} must be positive")
    if cz == 3:  # load loss in W and |Z| in pu on the winding base
        rr = 1e-6 * rr / sw
        xx = math.sqrt(max(xx * xx - rr * rr, 0.0))
    scale = (nomv / base_kv) ** 2 * sbase / sw if base_kv else sbase / sw
    return complex(rr, xx) * scale


def _transformers(path: Path, rows: list[tuple[int, str]], buses: dict[int, list[float]],
                  sbase: float) -> tuple[list[list[float]], list[str]]:
    out: list[list[float]] = []
    mags: list[str] = []
    k = 0
    star = 10 ** math.ceil(math.log10(max(buses) + 1))
    n_star = 0
    while k < len(rows):
        r1 = _Record(path, rows[k][0], _split(rows[k][1], path, rows[k][0]), "transformer")
        three = r1.int(2, 0, "K") != 0
        n = 5 if three else 4
        if k + n > len(rows):
            raise CaseFileError(path, r1.line, f"transformer record of {n} lines is cut short "
                                "by the end of the transformer data")
        rec = [r1] + [_Record(path, ln, _split(t, path, ln), "transformer")
                      for ln, t in rows[k + 1:k + n]]
        k += n
        ends = [abs(r1.int(j, name="IJK"[j])) for j in range(3 if three else 2)]
        for b in ends:
            if b not in buses:
                raise CaseFileError(path, r1.line, f"transformer: bus {b} is not a bus of the "
                                    "bus data")
        cw, cz, cm = (r1.int(j, 1, n) for j, n in ((4, "CW"), (5, "CZ"), (6, "CM")))
        for code, name in ((cw, "CW"), (cz, "CZ"), (cm, "CM")):
            if code not in ((1, 2) if name == "CM" else (1, 2, 3)):
                raise CaseFileError(path, r1.line, f"transformer: {name} = {code} is not a "
                                    "PSS/E code")
        stat = r1.int(11, 1, "STAT")
        kv = [buses[b][9] for b in ends]
        wind = [_winding(rec[2 + j], cw, kv[j], j + 1) for j in range(len(ends))]
        name = "-".join(map(str, ends))
        if not three:
            z = _impedance(rec[1], 0, cz, sbase, wind[0][1], kv[0], "1-2")
            tap = wind[0][0] / wind[1][0]
            out.append([ends[0], ends[1], z.real, z.imag, 0.0, rec[2].num(3, 0.0, "RATA1"),
                        rec[2].num(4, 0.0, "RATB1"), rec[2].num(5, 0.0, "RATC1"), tap,
                        wind[0][2], float(stat != 0), -360.0, 360.0])
            on = [stat != 0]
        else:
            n_star += 1
            sb = star + n_star
            z12 = _impedance(rec[1], 0, cz, sbase, wind[0][1], kv[0], "1-2")
            z23 = _impedance(rec[1], 3, cz, sbase, wind[1][1], kv[1], "2-3")
            z31 = _impedance(rec[1], 6, cz, sbase, wind[2][1], kv[2], "3-1")
            zs = [(z12 + z31 - z23) / 2, (z12 + z23 - z31) / 2, (z31 + z23 - z12) / 2]
            f = buses[ends[0]]
            buses[sb] = [sb, 1 if stat != 0 else 4, 0.0, 0.0, 0.0, 0.0, f[6],
                         rec[1].num(9, 1.0, "VMSTAR"), rec[1].num(10, 0.0, "ANSTAR"), 1.0,
                         f[10], 1.1, 0.9]
            off = {0: (0, 1, 2), 2: (1,), 3: (2,), 4: (0,)}.get(stat, ())
            on = [j not in off for j in range(3)]
            for j in range(3):
                rw = rec[2 + j]
                out.append([ends[j], sb, zs[j].real, zs[j].imag, 0.0, rw.num(3, 0.0, "RATA"),
                            rw.num(4, 0.0, "RATB"), rw.num(5, 0.0, "RATC"), wind[j][0],
                            wind[j][2], float(on[j]), -360.0, 360.0])
            name += f" (star bus {sb})"
        g, b = r1.num(7, 0.0, "MAG1"), r1.num(8, 0.0, "MAG2")
        if (g or b) and on[0]:
            if cm == 2:  # no-load loss in W, exciting current in pu on winding 1's base
                sw = rec[1].num(2, sbase, "SBASE1-2")
                gw = 1e-6 * g / sw
                bw = -math.sqrt(max(b * b - gw * gw, 0.0))
                scale = sw / sbase * (kv[0] / wind[0][1]) ** 2 if kv[0] else sw / sbase
                g, b = gw * scale, bw * scale
            bus1 = buses[ends[0]]
            bus1[4] += g * sbase
            bus1[5] += b * sbase
            mags.append(name)
    return out, mags


@dataclass(frozen=True)
class GeneratorSource:
    """A raw generator record's machine data: what dyr models take from it."""

    bus: int
    id: str
    mbase: float
    zr: float  # ZSORCE R, pu on MBASE (GENROU's r_a, as ANDES reads it)
    zx: float  # ZSORCE X, pu on MBASE (GENCLS's x'_d)
    line: int


def generator_sources(path: Path | str) -> list[GeneratorSource]:
    """The generator records' machine data, in the order of the case's gen table (records
    read_raw leaves out, WMOD 3, left out here too)."""
    path = Path(path)
    lines = path.read_text(errors="strict").replace("\r\n", "\n").split("\n")
    header, sec = _sections(path, lines)
    sbase = _Record(path, 1, header, "case identification").num(1, 100.0, "SBASE")
    out = []
    for r in _records(path, "generator", sec["generator"]):
        if r.int(26, 0, "WMOD") == 3:
            continue
        gid = (r.fields[1] or "1").strip().strip("'").strip()
        out.append(GeneratorSource(r.int(0, name="I"), gid, r.num(8, sbase, "MBASE"),
                                   r.num(9, 0.0, "ZR"), r.num(10, 1.0, "ZX"), r.line))
    return out
