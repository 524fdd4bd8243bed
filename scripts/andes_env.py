#!/usr/bin/env python3
"""Create (idempotently) the separate virtual environment that holds ANDES.

ANDES (pip ``andes``, GPL-3, https://github.com/CURENT/andes) is used only as a test oracle
and a benchmark peer. It lives in its own venv, ``<repo>/.venv-andes`` by default (the
environment variable SPM_ANDES_VENV overrides the path), and runs only as a subprocess
(``scripts/andes_oracle.py``): the product (spm_sim/, aec_node/) never imports it and its
dependencies never enter the product's venv.

Usage:
    .venv/bin/python scripts/andes_env.py          # create if missing, print its python
    .venv/bin/python scripts/andes_env.py --check  # only report whether it is usable

Library use (test fixture, benchmark), from the product's venv:
  ``ensure_andes_env() -> Path``: the ANDES venv's python (``AndesEnvError`` with the reason
      when it cannot be created);
  ``prepare_oracle()``: ANDES's one-time code generation into ~/.andes (~25 s the first time);
  ``matpower_tables(case)``, ``pq_config(load_model)``, ``classical_spec(...)``,
  ``genrou_spec(...)``, ``effective_ke(sim)``, ``oracle_events(...)``: the oracle's input,
      written from the product's own case and dynamics data so that both tools use exactly
      the same numbers;
  ``run_oracle(spec, workdir) -> dict``: run ``scripts/andes_oracle.py`` in a subprocess of
      the ANDES venv and read its npz.
The product-side helpers import spm_sim lazily; creating the venv needs numpy and the
standard library only.

Idempotent: a venv whose ``python -c "import andes"`` reports the pinned version is reused
as it is; otherwise it is (re)created and ``scripts/andes-requirements.txt`` installed.
A lock file serializes concurrent callers (pytest workers, the benchmark).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
import venv
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_VENV = REPO / ".venv-andes"
REQUIREMENTS = REPO / "scripts" / "andes-requirements.txt"
ORACLE = REPO / "scripts" / "andes_oracle.py"
ANDES_VERSION = "2.0.0"
ENV_VAR = "SPM_ANDES_VENV"  # override the venv location


class AndesEnvError(RuntimeError):
    """The ANDES venv could not be created or does not work."""


def venv_dir() -> Path:
    return Path(os.environ.get(ENV_VAR, str(DEFAULT_VENV)))


def venv_python(root: Path | None = None) -> Path:
    return (root or venv_dir()) / "bin" / "python"


def andes_version(python: Path) -> str | None:
    """The ANDES version importable by ``python``, or None."""
    if not python.exists():
        return None
    try:
        proc = subprocess.run(
            [str(python), "-c", "import andes, sys; sys.stdout.write(andes.__version__)"],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        log.warning("cannot run %s: %s", python, exc)
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


def _version_ok(version: str | None) -> bool:
    # ANDES may report a local suffix (e.g. "2.0.0+0.g..."); compare the release part.
    return version is not None and version.split("+")[0] == ANDES_VERSION


def _create(root: Path) -> None:
    if root.exists():
        log.info("removing unusable venv %s", root)
        shutil.rmtree(root)
    log.info("creating venv %s", root)
    venv.EnvBuilder(with_pip=True, clear=True).create(root)
    python = venv_python(root)
    cmd = [str(python), "-m", "pip", "install", "--quiet"]
    if REQUIREMENTS.exists():
        cmd += ["-r", str(REQUIREMENTS)]
    else:  # first bootstrap: the pins file is written from what pip resolved
        cmd += [f"andes=={ANDES_VERSION}"]
    log.info("running %s", " ".join(cmd))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, check=False)
    if proc.returncode != 0:
        raise AndesEnvError(
            f"pip install into {root} failed (rc={proc.returncode}):\n{proc.stderr[-3000:]}"
        )


@contextlib.contextmanager
def _venv_lock(root: Path) -> Iterator[None]:
    """Serialize creation and code generation across processes (pytest workers, scripts).

    The lock file lives outside the work tree (nothing to ignore in git), one per venv path.
    """
    tag = hashlib.sha1(str(root.resolve()).encode()).hexdigest()[:12]
    lock_path = Path(tempfile.gettempdir()) / f"spm-andes-venv-{tag}.lock"
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def ensure_andes_env() -> Path:
    """Return the ANDES venv's python, creating the venv first if needed."""
    root = venv_dir()
    root.parent.mkdir(parents=True, exist_ok=True)
    with _venv_lock(root):
        python = venv_python(root)
        if _version_ok(andes_version(python)):
            return python
        try:
            _create(root)
        except (OSError, subprocess.SubprocessError) as exc:
            raise AndesEnvError(f"cannot create {root}: {exc}") from exc
        version = andes_version(python)
        if not _version_ok(version):
            raise AndesEnvError(f"{python} imports andes {version!r}, want {ANDES_VERSION}")
        return python


# ----------------------------------------------------------------- product -> oracle input
# Constant-impedance loads from t = 0: ANDES PQ converts p0/q0 to Req = Ppf/v0^2,
# Xeq = Qpf/v0^2 at the power-flow voltage v0 (andes/models/static/pq.py); pq2z = 0 keeps the
# power flow itself constant-PQ whatever the voltage.
PQ_CONSTANT_Z = {"pq2z": 0, "p2p": 0.0, "p2i": 0.0, "p2z": 1.0, "q2q": 0.0, "q2i": 0.0,
                 "q2z": 1.0}


def pq_config(load_model: dict | None) -> dict[str, float]:
    """ANDES PQ config for a product load model ({kind: impedance} or {kind: zip, p_z, ...}).

    Equivalent parts: ANDES's Z part (Req v^2), I part (Ipeq v) and P part (Ppf) are the
    product's p_z (V/V0)^2, p_i (V/V0), p_p terms (spm_sim.loads). One difference: the
    product turns its constant-power part into an impedance below v_low; ANDES's PQ does
    that only in the power flow (pq2z), not in TDS, so constant-power parts compare only
    while every voltage stays above v_low.
    """
    lm = load_model or {"kind": "impedance"}
    if lm.get("kind", "impedance") == "impedance":
        return dict(PQ_CONSTANT_Z)
    return {"pq2z": 0, "p2p": float(lm.get("p_p", 0.0)), "p2i": float(lm.get("p_i", 0.0)),
            "p2z": float(lm.get("p_z", 0.0)), "q2q": float(lm.get("q_p", 0.0)),
            "q2i": float(lm.get("q_i", 0.0)), "q2z": float(lm.get("q_z", 0.0))}


def matpower_tables(case: Any) -> dict[str, Any]:
    """An spm_sim Case as the MATPOWER matrices the oracle reads (same numbers, MATPOWER units)."""

    from spm_sim.case import BRANCH_COLUMNS, BUS_COLUMNS, GEN_COLUMNS

    def table(data: dict, columns: tuple[str, ...]) -> list[list[float]]:
        cols = [c for c in columns if c in data]
        return np.column_stack([data[c] for c in cols]).tolist()

    from spm_sim.units import F_NOMINAL_HZ

    return {"base_mva": float(case.base_mva), "f_nominal_hz": F_NOMINAL_HZ,
            "bus": table(case.bus, BUS_COLUMNS),
            "gen": table(case.gen, GEN_COLUMNS), "branch": table(case.branch, BRANCH_COLUMNS)}


def oracle_events(case: Any, events: list[Any]) -> list[dict]:
    """Product events (spm_sim.events.Event, or dicts {t, kind, ...params}) as oracle events.

    bus_fault {bus, r, x} and fault_clear {bus} pass through (the product's defaults r = 0,
    x = 1e-4 are ANDES Fault's); line_outage / line_restore {from_bus, to_bus, circuit} become
    the branch row (spm_sim.events.branch_row), which the oracle toggles; gen_trip {machine}
    (1-based) becomes the 0-based machine whose synchronous generator the oracle toggles off.
    """
    from spm_sim.events import FAULT_R_DEFAULT, FAULT_X_DEFAULT, branch_row

    out = []
    for ev in events:
        if hasattr(ev, "params"):
            ev = {"t": ev.t, "kind": ev.kind, **ev.params}
        kind = ev["kind"]
        if kind in ("bus_fault", "fault_clear"):
            item = {"kind": kind, "t": float(ev["t"]), "bus": int(ev["bus"])}
            if kind == "bus_fault":
                item["r"] = float(ev.get("r", FAULT_R_DEFAULT))
                item["x"] = float(ev.get("x", FAULT_X_DEFAULT))
            out.append(item)
        elif kind in ("line_outage", "line_restore"):
            row = branch_row(case, int(ev["from_bus"]), int(ev["to_bus"]),
                             int(ev.get("circuit", 1)))
            out.append({"kind": kind, "t": float(ev["t"]), "branch_row": row})
        elif kind == "gen_trip":
            from spm_sim.interface import MachineId

            out.append({"kind": kind, "t": float(ev["t"]),
                        "machine": MachineId.parse(ev["machine"]).position})
        else:
            raise ValueError(f"event kind {kind!r} has no ANDES counterpart in the oracle")
    return out


def _tds(h: float, t_end: float, **extra: Any) -> dict[str, Any]:
    tds = {"h": float(h), "tf": float(t_end)}
    tds.update(extra)
    return tds


def classical_spec(case: Any, machines: Any, events: list[dict], h: float, t_end: float,
                   load_model: dict | None = None, **tds_extra: Any) -> dict[str, Any]:
    """GENCLS for every unit: E' behind x'_d, ra = 0, M = 2H, D, all on the system base.

    ``machines`` is an spm_sim.dynamics.MachineData (already on the system base); Sn is set
    to the system base so ANDES converts nothing.
    """

    m = len(machines)
    spec = matpower_tables(case)
    spec["machines"] = {
        "model": "GENCLS", "gen_rows": [int(r) for r in machines.gen_rows],
        "Sn": [float(case.base_mva)] * m, "M": (2.0 * np.asarray(machines.H)).tolist(),
        "D": np.asarray(machines.D, dtype=float).tolist(), "ra": [0.0] * m,
        "xd1": np.asarray(machines.xd_p, dtype=float).tolist(),
    }
    spec["pq"] = pq_config(load_model)
    spec["events"] = oracle_events(case, events)
    spec["tds"] = _tds(h, t_end, **tds_extra)
    return spec


def files_spec(raw: Path, dyr: Path, case: Any, events: list[Any], h: float, t_end: float,
               machine_model: str | list[str] = ("GENROU", "GENCLS"),
               load_model: dict | None = None,
               **tds_extra: Any) -> dict[str, Any]:
    """ANDES reads the raw and dyr files itself (andes_oracle.build_from_files): its own
    parsers and dyr parameter mapping, the product's faults."""
    models = [machine_model] if isinstance(machine_model, str) else list(machine_model)
    return {"raw": str(raw), "dyr": str(dyr), "machines": {"model": models},
            "pq": pq_config(load_model), "events": oracle_events(case, events),
            "tds": _tds(h, t_end, **tds_extra)}


# GENROU needs sub-transient data that the two-axis model does not have. ASSUMED for the
# benchmark only (it compares cost, not trajectories): x''_d = x''_q = 0.7 min(x'_d, x'_q),
# x_l = 0.6 x''_d, T''_d0 = 0.03 s, T''_q0 = 0.05 s (typical magnitudes as in P. Kundur,
# "Power System Stability and Control", 1994, Table 4.2: T''_d0 and T''_q0 of a few hundredths
# of a second, x'' below x').
GENROU_SUBTRANSIENT = {"ratio_x2": 0.7, "ratio_xl": 0.6, "Td20": 0.03, "Tq20": 0.05}
# ANDES's exciter lags need T > 0; the product's T_R = 0 (no transducer) becomes ANDES's
# default sensing lag.
ANDES_MIN_TR = 0.01


def _ieeex1_params(p: dict[str, float]) -> dict[str, float]:
    """IEEE 421.5 DC1C names -> ANDES IEEEX1 (DC1A-type; its V_R limits scale with V_T)."""
    return {"TR": max(p.get("T_R", 0.0), ANDES_MIN_TR), "TA": p["T_A"], "TB": p.get("T_B", 0.0),
            "TC": p.get("T_C", 0.0), "KA": p["K_A"], "VRMAX": p["V_RMAX"], "VRMIN": p["V_RMIN"],
            "KE": p.get("K_E", 1.0), "TE": p["T_E"], "KF1": p["K_F"], "TF1": p["T_F"],
            "E1": p.get("E_1", 0.0), "SE1": p.get("S_E1", 0.0),
            "E2": p.get("E_2", 1.0), "SE2": p.get("S_E2", 0.0)}


def _exac4_params(p: dict[str, float]) -> dict[str, float]:
    """IEEE 421.5 AC4C names -> ANDES EXAC4 (PSS/E EXAC4)."""
    return {"TR": max(p.get("T_R", 0.0), ANDES_MIN_TR), "VIMAX": p["V_IMAX"],
            "VIMIN": p["V_IMIN"], "TC": p["T_C"], "TB": p["T_B"], "KA": p["K_A"],
            "TA": p["T_A"], "VRMAX": p["V_RMAX"], "VRMIN": p["V_RMIN"], "KC": p.get("K_C", 0.0)}


def effective_ke(sim: Any) -> dict[int, float]:
    """K_E the product's DC1C banks use after initialization, by machine index.

    The product computes K_E = -S_E(E_FD0) for units given K_E = 0 (spm_sim.exciters);
    ANDES's IEEEX1 would keep K_E = 0, so the computed value is passed on. Reads the
    simulator's exciter groups (sim.model.groups: bank.ke, units); {} if it has none.
    """
    out: dict[int, float] = {}
    for grp in getattr(getattr(sim, "model", None), "groups", []) or []:
        ke = getattr(grp.bank, "ke", None)
        if ke is None:
            continue
        for j, value in zip(grp.units, ke, strict=True):
            out[int(j)] = float(value)
    return out


def genrou_spec(case: Any, machines: Any, events: list[dict], h: float, t_end: float,
                ke: dict[int, float] | None = None, load_model: dict | None = None,
                **tds_extra: Any) -> dict[str, Any]:
    """GENROU for every unit with the product's d/q data, IEEEX1 on DC1C units, EXAC4 on AC4C.

    ``ke``: per-machine K_E overriding the data's (see ``effective_ke``)."""

    m = len(machines)
    xd1 = np.asarray(machines.xd_p, dtype=float)
    xq1 = np.asarray(machines.xq_p, dtype=float)
    x2 = GENROU_SUBTRANSIENT["ratio_x2"] * np.minimum(xd1, xq1)
    spec = matpower_tables(case)
    spec["machines"] = {
        "model": "GENROU", "gen_rows": [int(r) for r in machines.gen_rows],
        "Sn": [float(case.base_mva)] * m, "M": (2.0 * np.asarray(machines.H)).tolist(),
        "D": np.asarray(machines.D, dtype=float).tolist(), "ra": [0.0] * m,
        "xd": np.asarray(machines.xd, dtype=float).tolist(),
        "xq": np.asarray(machines.xq, dtype=float).tolist(),
        "xd1": xd1.tolist(), "xq1": xq1.tolist(), "xd2": x2.tolist(), "xq2": x2.tolist(),
        "xl": (GENROU_SUBTRANSIENT["ratio_xl"] * x2).tolist(),
        "Td10": np.asarray(machines.Td0_p, dtype=float).tolist(),
        "Tq10": np.asarray(machines.Tq0_p, dtype=float).tolist(),
        "Td20": [GENROU_SUBTRANSIENT["Td20"]] * m, "Tq20": [GENROU_SUBTRANSIENT["Tq20"]] * m,
    }
    exciters = []
    for j, (kind, params) in enumerate(zip(machines.exciter, machines.exciter_params,
                                           strict=True)):
        if kind == "DC1C":
            p = _ieeex1_params(params)
            if ke and j in ke:
                p["KE"] = ke[j]
            exciters.append({"model": "IEEEX1", "machine": j, "params": p})
        elif kind == "AC4C":
            exciters.append({"model": "EXAC4", "machine": j, "params": _exac4_params(params)})
    spec["exciters"] = exciters
    spec["pq"] = pq_config(load_model)
    spec["events"] = oracle_events(case, events)
    spec["tds"] = _tds(h, t_end, **tds_extra)
    spec["record_buses"] = False
    return spec


def two_axis_limit_spec(case: Any, machines: Any, events: list[dict], h: float, t_end: float,
                        t2: float = 2e-4, ratio_x2: float = 0.7,
                        load_model: dict | None = None, **tds_extra: Any) -> dict[str, Any]:
    """ANDES has no two-axis model: GENROU with very fast sub-transient circuits instead.

    As T''_d0, T''_q0 -> 0 (saturation off, S10 = 0, S12 = 1) the damper fluxes follow the
    transient ones algebraically and GENROU tends to the two-axis model with the same
    x_d, x_q, x'_d, x'_q, T'_d0, T'_q0 (P. W. Sauer, M. A. Pai, "Power System Dynamics and
    Stability", 1998, Sec. 6.4-6.5, the two-axis model as the zero-sub-transient limit). No
    exciters (constant E_fd: the product's exciter_input "none"). A residual error of order
    h remains after each event: the stator current jumps with x'' in GENROU and the
    trapezoid, with h >> T'', cannot resolve its decay to the x' value.
    """
    spec = genrou_spec(case, machines, events, h, t_end, load_model=load_model, **tds_extra)
    mach = spec["machines"]
    x2 = ratio_x2 * np.minimum(np.asarray(mach["xd1"]), np.asarray(mach["xq1"]))
    m = len(x2)
    mach.update({"xd2": x2.tolist(), "xq2": x2.tolist(), "xl": (0.5 * x2).tolist(),
                 "Td20": [float(t2)] * m, "Tq20": [float(t2)] * m})
    spec["exciters"] = []
    spec["record_buses"] = True
    return spec


# ------------------------------------------------------------------------ running the oracle
def prepare_oracle(timeout: float = 600.0) -> float:
    """ANDES's one-time code generation (into ~/.andes); returns the wall time it took."""
    python = ensure_andes_env()
    t0 = time.perf_counter()
    with _venv_lock(venv_dir()):  # one code generation into ~/.andes at a time
        try:
            proc = subprocess.run([str(python), str(ORACLE), "--prepare"],
                                  capture_output=True, text=True, timeout=timeout, check=False)
        except subprocess.TimeoutExpired as exc:
            raise AndesEnvError(f"ANDES code generation took more than {timeout} s") from exc
    if proc.returncode != 0:
        raise AndesEnvError(f"andes_oracle.py --prepare failed:\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t0


def run_oracle(spec: dict[str, Any], workdir: Path, timeout: float = 900.0) -> dict[str, Any]:
    """Run the oracle on ``spec`` in the ANDES venv; its npz as a dict (plus ``process_wall``)."""

    python = ensure_andes_env()
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    spec_path = workdir / "andes_input.json"
    out_path = workdir / "andes_output.npz"
    spec_path.write_text(json.dumps(spec))
    t0 = time.perf_counter()
    proc = subprocess.run([str(python), str(ORACLE), str(spec_path), str(out_path)],
                          capture_output=True, text=True, timeout=timeout, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 2) or not out_path.exists():
        raise AndesEnvError(f"andes_oracle.py failed (rc={proc.returncode}):\n"
                            f"{proc.stderr[-4000:]}")
    with np.load(out_path) as data:
        out = {k: data[k] for k in data.files}
    out["process_wall"] = wall
    out["stderr"] = proc.stderr
    return out


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only check, do not create")
    args = parser.parse_args()
    if args.check:
        version = andes_version(venv_python())
        print(f"{venv_python()}: andes {version}")
        return 0 if _version_ok(version) else 1
    try:
        python = ensure_andes_env()
    except AndesEnvError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(python)
    return 0


if __name__ == "__main__":
    sys.exit(main())
