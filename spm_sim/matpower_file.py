"""Reader of MATPOWER case files (``.m``, MATPOWER caseformat version 1 or 2).

A case file is a MATLAB function whose body assigns the fields of one struct:
``function mpc = case14`` ... ``mpc.baseMVA = 100;`` ``mpc.bus = [ ... ];``. This reader does
not run MATLAB: it reads the literal assignments ``NAME.FIELD = <number | 'string' | [matrix]
| {cell}>;`` of the returned struct, the way MATPOWER's own loadcase sees a case file that
only holds data (every case MATPOWER, pglib-opf and ANDES ship is of that kind). A statement
that is anything else (a computation, an indexed assignment ``mpc.gen(:, 2) = ...``) is an
error naming the file and line, never a guess.

Fields used: baseMVA, bus, gen, branch (MATPOWER User's Manual, Appendix B; columns past the
ones the power flow uses are kept). Ignored with a note, as runpf ignores them: version,
gencost, areas, bus_name and the other OPF and naming fields. ``dcline`` (MATPOWER's dc-line
extension changes the power flow) is an unsupported record.
Why a reader of our own rather than a library: docs/cases.md ("Why our own readers").
"""

from __future__ import annotations

import bisect
import re
from pathlib import Path

import numpy as np

from spm_sim.case_io import CaseFileError, CaseTables, Unsupported, settle_unsupported

USED = ("baseMVA", "bus", "gen", "branch")
MIN_COLUMNS = {"bus": 13, "gen": 10, "branch": 11}
IGNORED = ("version", "gencost", "areas", "bus_name", "gentype", "genfuel", "branch_name",
           "gen_name", "A", "l", "u", "N", "fparm", "H", "Cw", "z0", "zl", "zu", "userfcn",
           "bus_geo", "branch_geo", "comment")
UNSUPPORTED = {"dcline": "MATPOWER dc line (toggle_dcline)",
               "dclinecost": "MATPOWER dc line cost"}

_FUNCTION = re.compile(r"^\s*function\s+(?:(\w+)\s*=\s*)?(\w+)")
_ASSIGN = re.compile(r"(\w+)\.(\w+)\s*=\s*")
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eEdD][+-]?\d+)?$|[+-]?(inf|Inf|nan|NaN)$")


def _strip_comments(text: str) -> str:
    """The text with MATLAB comments (% to the end of the line, outside quotes) blanked, so
    offsets and line numbers stay those of the file."""
    out = []
    for line in text.split("\n"):
        quote = False
        cut = len(line)
        for i, ch in enumerate(line):
            if ch == "'":
                # a quote after a name, a number or a closing bracket is a transpose
                prev = line[:i].rstrip()[-1:] if not quote else ""
                if quote or not (prev.isalnum() or prev in ")]}_.'"):
                    quote = not quote
            elif ch == "%" and not quote:
                cut = i
                break
        out.append(line[:cut] + " " * (len(line) - cut))
    return "\n".join(out)


class _Source:
    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.text = text
        self.starts = [0] + [m.end() for m in re.finditer("\n", text)]

    def line(self, offset: int) -> int:
        return bisect.bisect_right(self.starts, offset)

    def error(self, offset: int, message: str) -> CaseFileError:
        return CaseFileError(self.path, self.line(offset), message)


def _number(tok: str, src: _Source, at: int) -> float:
    if not _NUMBER.match(tok):
        raise src.error(at, f"expected a number in the matrix, got {tok!r}")
    return float(tok.replace("d", "e").replace("D", "e"))


def _matrix(src: _Source, start: int, end: int, field: str) -> np.ndarray:
    """The numeric matrix between '[' (start) and ']' (end)."""
    body = src.text[start + 1:end].replace("...\n", "   \n")
    rows: list[tuple[int, list[float]]] = []
    pos = start + 1
    for chunk in re.split(r"([;\n])", body):
        if chunk in (";", "\n"):
            pos += 1
            continue
        toks = [(m.group(), pos + m.start()) for m in re.finditer(r"[^\s,]+", chunk)]
        if toks:
            rows.append((toks[0][1], [_number(t, src, at) for t, at in toks]))
        pos += len(chunk)
    if not rows:
        return np.zeros((0, MIN_COLUMNS.get(field, 0)))
    width = len(rows[0][1])
    for at, vals in rows:
        if len(vals) != width:
            raise src.error(at, f"mpc.{field}: row of {len(vals)} values, the first row has "
                            f"{width}")
    return np.array([vals for _, vals in rows], dtype=float)


def _closing(src: _Source, start: int, opening: str, closing: str, field: str) -> int:
    depth = 0
    quote = False
    for i in range(start, len(src.text)):
        ch = src.text[i]
        if ch == "'" and opening == "{":
            quote = not quote
        elif quote:
            continue
        elif ch == opening:
            depth += 1
        elif ch == closing:
            depth -= 1
            if depth == 0:
                return i
    raise src.error(start, f"mpc.{field}: '{opening}' is never closed with '{closing}'")


def read_matpower(path: Path | str, drop_unsupported: bool = False) -> CaseTables:
    """The case in a MATPOWER ``.m`` file (CaseFileError / UnsupportedRecordError)."""
    path = Path(path)
    try:
        raw = path.read_text(errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise CaseFileError(path, None, f"cannot read the file ({exc})") from exc
    src = _Source(path, _strip_comments(raw.replace("\r\n", "\n")))
    text = src.text
    pos = 0
    struct = "mpc"
    name = path.stem
    m = _FUNCTION.search(text)
    if m:
        struct = m.group(1) or struct
        name = m.group(2)
        pos = m.end()
    elif not re.search(r"\w+\.baseMVA\s*=", text):
        raise CaseFileError(path, None, "not a MATPOWER case file: no 'function mpc = NAME' "
                            "line and no 'mpc.baseMVA = ...' assignment")
    fields: dict[str, object] = {}
    lines: dict[str, int] = {}
    notes: list[str] = []
    unsupported: list[Unsupported] = []
    while True:
        # the next statement: skip blanks and separators
        while pos < len(text) and text[pos] in " \t\n;,":
            pos += 1
        if pos >= len(text):
            break
        if re.match(r"(end|return)\b", text[pos:]):
            pos = text.find("\n", pos) if "\n" in text[pos:] else len(text)
            continue
        a = _ASSIGN.match(text, pos)
        if not a or a.group(1) != struct:
            stmt = text[pos:text.find("\n", pos) if "\n" in text[pos:] else None].strip()
            raise src.error(pos, f"unsupported statement {stmt[:60]!r}: a case file read "
                            f"here holds only literal assignments '{struct}.FIELD = ...;'")
        fname, at, vstart = a.group(2), pos, a.end()
        if fname in fields:
            raise src.error(at, f"{struct}.{fname} is assigned twice")
        opening = text[vstart:vstart + 1]
        if opening in "[{":
            close = _closing(src, vstart, opening, "]" if opening == "[" else "}", fname)
            value: object = (_matrix(src, vstart, close, fname) if opening == "["
                             else text[vstart + 1:close])
            pos = close + 1
        else:
            stop = re.compile(r"[;\n]").search(text, vstart)
            end = stop.start() if stop else len(text)
            tok = text[vstart:end].strip()
            if tok.startswith("'") and tok.endswith("'") and len(tok) >= 2:
                value = tok[1:-1]
            elif _NUMBER.match(tok):
                value = float(tok)
            else:
                raise src.error(at, f"{struct}.{fname} = {tok[:40]!r}: expected a number, a "
                                "'string', a [matrix] or a {cell}")
            pos = end
        fields[fname] = value
        lines[fname] = src.line(at)
        if fname in UNSUPPORTED and isinstance(value, np.ndarray) and len(value):
            unsupported += [Unsupported(f"{struct}.{fname} row {k + 1}: {UNSUPPORTED[fname]}",
                                        path, lines[fname] + k + 1) for k in range(len(value))]
        elif fname not in USED:
            kind = "ignored" if fname in IGNORED else "ignored (not a power-flow field)"
            notes.append(f"{struct}.{fname} ({path.name}:{lines[fname]}) {kind}")

    for fname in USED:
        if fname not in fields:
            raise CaseFileError(path, None, f"{struct}.{fname} is missing")
    if not isinstance(fields["baseMVA"], float) or not fields["baseMVA"] > 0:
        raise CaseFileError(path, lines["baseMVA"], f"{struct}.baseMVA must be a positive "
                            f"number, got {fields['baseMVA']!r}")
    tables = {}
    for fname in ("bus", "gen", "branch"):
        value = fields[fname]
        if not isinstance(value, np.ndarray):
            raise CaseFileError(path, lines[fname], f"{struct}.{fname} must be a [matrix]")
        if value.shape[1] < MIN_COLUMNS[fname]:
            raise CaseFileError(path, lines[fname], f"{struct}.{fname} has {value.shape[1]} "
                                f"columns; MATPOWER's caseformat needs at least "
                                f"{MIN_COLUMNS[fname]}")
        tables[fname] = value
    notes += settle_unsupported(unsupported, drop_unsupported,
                                "Remove them, or read with drop_unsupported (a scenario's "
                                "'case: {matpower: FILE, drop_unsupported: true}').")
    return CaseTables(name=name, base_mva=float(fields["baseMVA"]), bus=tables["bus"],
                      gen=tables["gen"], branch=tables["branch"],
                      source=f"MATPOWER case file {path.name}", notes=notes)
