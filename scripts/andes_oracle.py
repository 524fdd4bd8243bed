#!/usr/bin/env python3
"""Run one time-domain simulation in ANDES from case data written by the product side.

Runs ONLY inside the ANDES venv (``scripts/andes_env.py`` creates it):

    .venv-andes/bin/python scripts/andes_oracle.py INPUT.json OUTPUT.npz
    .venv-andes/bin/python scripts/andes_oracle.py --prepare      # code generation only

ANDES 2.0.0 (H. Cui, F. Li, K. Tomsovic, "Hybrid Symbolic-Numeric Framework for Power System
Modeling and Analysis", IEEE Trans. Power Systems 36(2), 2021; https://github.com/CURENT/andes,
GPL-3) is a test oracle and benchmark peer. The product never imports it; this script is its
only user, and it talks to the product through files: the product writes the input JSON from
its own case and dynamics data (so both tools use exactly the same numbers), this script writes
the results to an npz.

Input JSON, either case files ANDES reads itself:
  raw, dyr: a PSS/E raw file and its dyr (andes.load(raw, addfile=dyr): ANDES's own parsers
      and parameter mapping); machines: {model: the dyr's machine model, e.g. GENROU, or a
      list of them, e.g. [GENROU, GENCLS]: the outputs concatenated in that order};
      pq, events (bus_fault / fault_clear only), tds, pflow_tol as below. ANDES's 1e-8 line
      regularization is subtracted after the per-unit conversion (as
      scripts/andes_pf_oracle.py does).
or the product's data (all powers/impedances per unit on ``base_mva`` unless said otherwise):
  base_mva: float;  f_nominal_hz: float (default 60)
  bus, gen, branch: MATPOWER matrices (MATPOWER units: MW, MVAr, degrees), as lists of rows;
      converted with ANDES's own MATPOWER reader ``andes.io.matpower.mpc2system``.
  machines: {model: GENCLS | GENROU, gen_rows: [...], then per-machine lists on the
      machine base ``Sn`` (give Sn = base_mva to pass system-base values unconverted):
      Sn, M (= 2H, s), D, ra, xd1 (GENCLS); GENROU adds xd, xq, xq1, xd2, xq2, xl,
      Td10, Tq10, Td20, Tq20}
  exciters: optional list of {model: IEEEX1 | EXAC4, machine: 0-based machine index,
      params: {ANDES parameter name: value}}
  pq: {pq2z, p2p, p2i, p2z, q2q, q2i, q2z}  ANDES PQ config (constant-impedance loads:
      p2z = q2z = 1; ANDES converts at the power-flow voltage, Req = Ppf / v0^2)
  events: list of {kind: bus_fault, t, bus, r, x} | {kind: fault_clear, t, bus}
      | {kind: line_outage | line_restore, t, branch_row (0-based row of the branch table)}
      | {kind: gen_trip, t, machine (0-based index into machines)}: a Toggle on the unit's
      synchronous generator (GENCLS/GENROU u -> 0: its δ and ω equations are multiplied by
      u, so they freeze, and its current injection into the network is multiplied by u)
  tds: {h, tf, tol, max_iter}  (fixed step: fixt = 1, shrinkt = 0)
  record_buses: bool (store bus V and angle time series; default true)
  compensate_line_regularization: bool (default true; see build_system)
  pflow_tol: ANDES PFlow tolerance (its default 1e-6 if absent)
  tds extras: event_eps (s, ANDES steps to t_e -/+ eps around events, default 1e-4),
      honest (1: Jacobian every Newton iteration), strict_fixed_step (default true)

Output npz: t, delta (rad), omega (pu speed, 1 = synchronous), pe (pu, system base),
  delta0, omega0 (initialized states at t = 0; ANDES's time series starts at the first step),
  gen_bus, gen_id (each machine's bus and PSS/E machine id),
  [v, a: bus voltage magnitude and angle], pf_vm, pf_va (rad, bus order of the input),
  gen_bus, pq_bus, pq_req, pq_xeq, pq_v0 (ANDES PQ's constant-impedance equivalents and the
  voltage they were taken at), pq_config (PQ config values in PQ_CONFIG_KEYS order),
  timing_* (s: import, build, pflow, tds_init, tds_run), step_wall (s, one entry per accepted
  or rejected trapezoid step, measured from call to call of TDS.itm_step so it covers the
  whole loop iteration), step_cpu (the same in thread CPU time), step_niter (Newton
  iterations of each of those steps), n_steps, andes_version, converged.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("andes_oracle")

ANDES_LINE_REGULARIZATION = 1e-8
PQ_CONFIG_KEYS = ("pq2z", "p2p", "p2i", "p2z", "q2q", "q2i", "q2z")
GENROU_KEYS = ("xd", "xq", "xq1", "xd2", "xq2", "xl", "Td10", "Tq10", "Td20", "Tq20")


def _import_andes() -> tuple[Any, float]:
    t0 = time.perf_counter()
    import andes  # only importable in .venv-andes

    return andes, time.perf_counter() - t0


def _quiet(andes: Any) -> None:
    """ANDES's console output down to warnings (its own handler and ours)."""
    andes.config_logger(stream_level=logging.WARNING)
    logging.getLogger("andes").setLevel(logging.WARNING)


def prepare() -> None:
    """Generate ANDES's numerical code into ~/.andes once (the ~25 s first-run cost)."""
    andes, _ = _import_andes()
    _quiet(andes)
    ss = andes.System(default_config=True, no_output=True)
    ss.undill()  # loads ~/.andes/pycode, generating it if missing or stale
    log.info("ANDES %s code ready", andes.__version__)


def _pair_faults(events: list[dict]) -> list[dict]:
    """bus_fault + later fault_clear on the same bus -> one ANDES Fault (tf, tc)."""
    faults: list[dict] = []
    for ev in sorted(events, key=lambda e: e["t"]):
        if ev["kind"] == "bus_fault":
            faults.append({"bus": int(ev["bus"]), "tf": float(ev["t"]),
                           "rf": float(ev.get("r", 0.0)), "xf": float(ev.get("x", 1e-4)),
                           "tc": None})
        elif ev["kind"] == "fault_clear":
            open_ = [f for f in faults if f["bus"] == int(ev["bus"]) and f["tc"] is None]
            if not open_:
                raise ValueError(f"fault_clear at t={ev['t']} on bus {ev['bus']}: no open fault")
            open_[-1]["tc"] = float(ev["t"])
    return faults


def build_from_files(andes: Any, spec: dict) -> Any:
    """An ANDES System from a raw and dyr file, read by ANDES itself, with the spec's
    faults."""
    ss = andes.load(spec["raw"], addfile=spec["dyr"], setup=False, no_output=True,
                    default_config=True)
    if ss is None:
        raise RuntimeError(f"ANDES could not read {spec['raw']} / {spec['dyr']}")
    events = spec.get("events", []) or []
    unsupported = {e["kind"] for e in events} - {"bus_fault", "fault_clear"}
    if unsupported:
        raise ValueError(f"events not supported with case files: {sorted(unsupported)}")
    for k, f in enumerate(_pair_faults(events)):
        params = {"idx": f"F{k}", "bus": f["bus"], "tf": f["tf"], "rf": f["rf"], "xf": f["xf"]}
        if f["tc"] is not None:
            params["tc"] = f["tc"]
        ss.add("Fault", params)
    for key, val in (spec.get("pq") or {}).items():
        setattr(ss.PQ.config, key, val)
    ss.setup()
    ss.Line.r.v[:] -= ANDES_LINE_REGULARIZATION
    ss.Line.x.v[:] -= ANDES_LINE_REGULARIZATION
    return ss


def build_system(andes: Any, spec: dict) -> Any:
    """An ANDES System built from the product's data (not from ANDES's own case files)."""
    if "raw" in spec:
        return build_from_files(andes, spec)
    from andes.io.matpower import mpc2system

    ss = andes.System(default_config=True, no_output=True)
    ss.undill()
    mpc = {
        "baseMVA": float(spec["base_mva"]),
        "bus": np.asarray(spec["bus"], dtype=float),
        "gen": np.asarray(spec["gen"], dtype=float),
        "branch": np.asarray(spec["branch"], dtype=float),
    }
    if spec.get("compensate_line_regularization", True):
        # ANDES's Line adds 1e-8 to r and to x in its series admittance,
        # y_hk = 1 / ((r + 1e-8) + j (x + 1e-8)) (andes/models/line/line.py); subtracting it
        # here makes ANDES's network exactly the product's (MATPOWER's) one. Without this the
        # power flows differ by up to 1.7e-7 rad (branches 68-116, 68-69, ... are short).
        mpc["branch"] = mpc["branch"].copy()
        mpc["branch"][:, 2] -= ANDES_LINE_REGULARIZATION
        mpc["branch"][:, 3] -= ANDES_LINE_REGULARIZATION
    if mpc["gen"].shape[1] < 21:  # mpc2system reads only the first 10 columns
        mpc["gen"] = np.pad(mpc["gen"], ((0, 0), (0, 21 - mpc["gen"].shape[1])))
    mpc2system(mpc, ss)

    mach = spec["machines"]
    model = mach["model"]
    if model not in ("GENCLS", "GENROU"):
        raise ValueError(f"machine model {model!r}: GENCLS or GENROU")
    # mpc2system numbers the static generators 1, 2, ... in gen-table order
    static_idx = [int(r) + 1 for r in mach["gen_rows"]]
    gen_bus = [int(spec["gen"][int(r)][0]) for r in mach["gen_rows"]]
    fn = float(spec.get("f_nominal_hz", 60.0))
    syn_idx = []
    for j, (gidx, bus) in enumerate(zip(static_idx, gen_bus, strict=True)):
        vn = ss.Bus.Vn.v[ss.Bus.idx2uid(bus)]
        params = {"idx": f"G{j}", "bus": bus, "gen": gidx, "Vn": vn, "fn": fn,
                  "Sn": float(mach["Sn"][j]), "M": float(mach["M"][j]),
                  "D": float(mach["D"][j]), "ra": float(mach["ra"][j]),
                  "xd1": float(mach["xd1"][j])}
        if model == "GENROU":
            params.update({k: float(mach[k][j]) for k in GENROU_KEYS})
        ss.add(model, params)
        syn_idx.append(f"G{j}")

    for k, exc in enumerate(spec.get("exciters", []) or []):
        params = {"idx": f"X{k}", "syn": syn_idx[int(exc["machine"])]}
        params.update({p: float(v) for p, v in exc["params"].items()})
        ss.add(exc["model"], params)

    events = spec.get("events", []) or []
    for k, f in enumerate(_pair_faults(events)):
        params = {"idx": f"F{k}", "bus": f["bus"], "tf": f["tf"], "rf": f["rf"], "xf": f["xf"]}
        if f["tc"] is not None:
            params["tc"] = f["tc"]
        ss.add("Fault", params)
    toggles = [e for e in events if e["kind"] in ("line_outage", "line_restore")]
    for k, ev in enumerate(toggles):
        # mpc2system adds one Line per branch row, in order; a Toggle negates the status
        line = ss.Line.idx.v[int(ev["branch_row"])]
        ss.add("Toggle", {"idx": f"T{k}", "model": "Line", "dev": line, "t": float(ev["t"])})
    trips = [e for e in events if e["kind"] == "gen_trip"]
    for k, ev in enumerate(trips):
        ss.add("Toggle", {"idx": f"TG{k}", "model": model, "dev": syn_idx[int(ev["machine"])],
                          "t": float(ev["t"])})
    known = {"bus_fault", "fault_clear", "line_outage", "line_restore", "gen_trip"}
    unsupported = {e["kind"] for e in events} - known
    if unsupported:
        raise ValueError(f"events not supported by the oracle: {sorted(unsupported)}")

    for key, val in (spec.get("pq") or {}).items():
        setattr(ss.PQ.config, key, val)
    ss.setup()
    return ss


def _configure_tds(ss: Any, tds: dict) -> None:
    cfg = ss.TDS.config
    cfg.tf = float(tds["tf"])
    cfg.tstep = float(tds["h"])
    cfg.fixt = 1
    cfg.shrinkt = 0
    cfg.tol = float(tds.get("tol", cfg.tol))
    cfg.max_iter = int(tds.get("max_iter", cfg.max_iter))
    cfg.criteria = 0  # no early stop on the angle-separation criterion
    cfg.no_tqdm = 1
    # ANDES steps to t_e - eps and t_e + eps around each event time t_e
    # (System.store_switch_times, eps = 1e-4 by default). A tiny eps keeps the time grid of
    # the product (k*h) while the eps step after the event still re-solves the network with
    # the new topology before the next full step (right-limit algebraic state at t_e).
    eps = float(tds.get("event_eps", 1e-4))
    ss.store_switch_times = functools.partial(ss.store_switch_times, eps=eps)
    cfg.honest = int(tds.get("honest", cfg.honest))


def _pin_step_size(ss: Any) -> None:
    """Make fixt=1 a truly fixed step.

    With fixt=1 ANDES still scales the next step by 0.95 when Newton took 7-14 iterations and
    grows it back by 1.1 (ImplicitIter.calc_h in andes/routines/daeint.py), so the time grid
    drifts off k*h. After a converged step the next step is reset to tstep here; the event
    clamps in TDS.calc_h still apply on top of it.
    """
    tds = ss.TDS
    method_calc_h = tds.method.calc_h

    def calc_h(tds_: Any) -> None:
        method_calc_h(tds_)
        if tds_.converged and not tds_.busted:
            tds_.deltat = tds_.config.tstep

    tds.method.calc_h = calc_h


def _instrument_steps(ss: Any) -> tuple[list[tuple[float, float]], list[int]]:
    """Record perf_counter at each call of TDS.itm_step (one call per trapezoid step) and
    the Newton iterations each step took."""
    stamps: list[tuple[float, float]] = []
    niter: list[int] = []
    inner = ss.TDS.itm_step

    def timed_step() -> bool:
        stamps.append((time.perf_counter(), time.thread_time()))
        ok = inner()
        niter.append(int(ss.TDS.niter))
        return ok

    ss.TDS.itm_step = timed_step
    return stamps, niter


def run(spec: dict) -> dict[str, Any]:
    andes, t_import = _import_andes()
    _quiet(andes)
    t0 = time.perf_counter()
    ss = build_system(andes, spec)
    t1 = time.perf_counter()
    if "pflow_tol" in spec:
        ss.PFlow.config.tol = float(spec["pflow_tol"])
    ss.PFlow.run()
    if not ss.PFlow.converged:
        raise RuntimeError("ANDES power flow did not converge")
    t2 = time.perf_counter()
    # the solved power flow, read from the DAE vector
    pf_vm = np.array(ss.dae.y[ss.Bus.v.a], dtype=float)
    pf_va = np.array(ss.dae.y[ss.Bus.a.a], dtype=float)
    _configure_tds(ss, spec["tds"])
    ss.TDS.init()
    if not ss.TDS.initialized:
        raise RuntimeError("ANDES TDS initialization failed")
    if spec["tds"].get("strict_fixed_step", True):
        _pin_step_size(ss)  # after TDS.init, which re-creates TDS.method
    t3 = time.perf_counter()
    # one machine model, or a list of them (a dyr's GENROU and GENCLS), in that order
    models = spec["machines"]["model"]
    gens = [getattr(ss, m) for m in ([models] if isinstance(models, str) else models)]
    gens = [g for g in gens if g.n > 0]
    addr = {k: np.concatenate([getattr(g, k).a for g in gens]) for k in ("delta", "omega", "Pe")}
    delta0 = np.array(ss.dae.x[addr["delta"]], dtype=float)
    omega0 = np.array(ss.dae.x[addr["omega"]], dtype=float)
    stamps, niter = _instrument_steps(ss)
    converged = bool(ss.TDS.run())
    t4 = time.perf_counter()
    stamps.append((t4, time.thread_time()))
    # the first entry is the t=0 step (ANDES re-solves the initial point): keep it out
    steps = np.diff(np.array(stamps), axis=0)[1:]
    step_wall, step_cpu = steps[:, 0], steps[:, 1]

    ts = ss.dae.ts
    out: dict[str, Any] = {
        "t": np.array(ts.t, dtype=float),
        "delta": np.array(ts.x[:, addr["delta"]], dtype=float),
        "omega": np.array(ts.x[:, addr["omega"]], dtype=float),
        "pe": np.array(ts.y[:, addr["Pe"]], dtype=float),
        "delta0": delta0,
        "omega0": omega0,
        "pf_vm": pf_vm,
        "pf_va": pf_va,
        "bus_numbers": np.array(ss.Bus.idx.v, dtype=int),
        "gen_bus": np.concatenate([np.array(g.bus.v, dtype=int) for g in gens]),
        # the PSS/E machine id of each (from raw files; "" otherwise)
        "gen_id": np.concatenate([np.array([str(s or "").strip() for s in g.subidx.v])
                                  for g in gens]),
        "timing_import": t_import,
        "timing_build": t1 - t0,
        "timing_pflow": t2 - t1,
        "timing_tds_init": t3 - t2,
        "timing_tds_run": t4 - t3,
        "step_wall": step_wall,
        "step_cpu": step_cpu,
        "step_niter": np.array(niter[1:], dtype=int),
        "n_steps": len(step_wall),
        "andes_version": andes.__version__,
        "converged": converged,
    }
    # constant-impedance equivalents ANDES computed at TDS init (Req = Ppf / v0^2 etc.)
    out["pq_bus"] = np.array(ss.PQ.bus.v, dtype=int)
    out["pq_req"] = np.array(ss.PQ.Req.v, dtype=float)
    out["pq_xeq"] = np.array(ss.PQ.Xeq.v, dtype=float)
    out["pq_v0"] = np.array(ss.PQ.v0.v, dtype=float)
    out["pq_config"] = np.array([float(getattr(ss.PQ.config, k)) for k in PQ_CONFIG_KEYS])
    if spec.get("record_buses", True):
        out["v"] = np.array(ts.y[:, ss.Bus.v.a], dtype=float)
        out["a"] = np.array(ts.y[:, ss.Bus.a.a], dtype=float)
    return out


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s %(levelname)s %(message)s")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input", nargs="?", type=Path, help="input JSON")
    parser.add_argument("output", nargs="?", type=Path, help="output npz")
    parser.add_argument("--prepare", action="store_true", help="only generate ANDES code")
    args = parser.parse_args()
    if args.prepare:
        prepare()
        return 0
    if args.input is None or args.output is None:
        parser.error("INPUT.json and OUTPUT.npz are required (or --prepare)")
    spec = json.loads(args.input.read_text())
    out = run(spec)
    np.savez(args.output, **out)
    log.info("wrote %s (%d steps, converged=%s)", args.output, out["n_steps"], out["converged"])
    return 0 if out["converged"] else 2


if __name__ == "__main__":
    sys.exit(main())
