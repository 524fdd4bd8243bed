"""Cross-check of the grid simulator against ANDES (independent oracle, separate venv).

Same system in both tools, built from the product's own data (config/case118 and
config/case118_dynamics.yaml, written to the oracle's input by scripts/andes_env.py):
- all 54 units classical: constant E' behind x'_d, r_a = 0, the product's H and D on the
  system base (ANDES GENCLS with M = 2H, Sn = 100 MVA so ANDES converts nothing);
- static loads converted at the power-flow voltages (ANDES PQ with pq2z = 0, so the power
  flow is constant-PQ, and p2p/p2i/p2z, q2q/q2i/q2z = the product's ZIP split from t = 0);
  no exciters, no governors;
- ANDES's Line adds 1e-8 pu to r and x (andes/models/line/line.py); the oracle subtracts it
  so both networks are MATPOWER's exactly (power flows then agree to ~1e-14);
- the same fixed step h and 0-3 s. ANDES: implicit trapezoid, fixt = 1, shrinkt = 0,
  tol = 1e-10 with a Jacobian update each Newton iteration (honest = 1), the step pinned to h
  (ANDES otherwise rescales a "fixed" step after slow Newton convergence), and its event
  steps t_e -/+ eps with eps = 1e-7 s, so its time grid stays k*h and the network is
  re-solved at t_e before the next full step, which is what the product does
  (spm_sim.simulator: at t_e the algebraic variables are re-solved with the states frozen).
Cases (CASES): constant-impedance loads with a three-phase fault at bus 30 (r = 0,
x = 1e-4 pu: ANDES Fault's default and the product's) at 0.5 s, cleared at 0.6 s with the
trip of line 30-38 (ANDES Toggle on the Line), at h = 10 ms and h = 1/120 s; the same with
50 % Z + 50 % I loads; constant-power loads with the trip of line 38-65 (no fault: the
product switches constant power to an impedance below 0.7 pu, ANDES's PQ does not in TDS);
constant-impedance loads with the trip of unit 5 (450 MW at bus 10: the product's gen_trip,
ANDES's Toggle on its GENCLS). The trip semantics are the same in both: ANDES multiplies the
GENCLS's δ and ω equations and its current injection by its status u, so at u = 0 its rotor
is frozen and it injects nothing, which is what the product's SPMModel.trip does (the
classical model's E' is constant anyway); the frozen unit's δ and ω are compared as well.
Measured (gen trip): max |Δω| 1.1e-8 pu, max |Δ(δ_j - δ_1)| 3.3e-5° (on the frozen unit:
ANDES's samples after the event lie 1e-7 s later, and the others' angles drift at several
rad/s after the trip, so δ_1 moves ~7e-7 rad in that offset).
One more case checks the two-axis machine equations (E'_d, E'_q dynamics and the paper's
flipped d-axis) where ANDES has no two-axis model: the product's two-axis machines with
constant E_fd against ANDES GENROU with sub-transient time constants of 0.2 ms (its
zero-sub-transient limit is the two-axis model, andes_env.two_axis_limit_spec), h = 2 ms;
the error left is of order h (x'' current jump at events), measured 2.6e-5 pu / 0.043°.

Compared at every sample t_k = k h, k >= 1 (ANDES's samples after an event are at
t_k + 1e-7 s; the states are continuous, so the offset is ~1e-8 in ω):
- rotor speed deviation in pu (product ω / ω_s, ANDES ω - 1): |Δ| <= 1e-4;
- rotor angles relative to machine 1 (δ_j - δ_1) and to the centre of inertia (H-weighted):
  |Δ| <= 0.1°. Both tools start from the same power flow with the reference bus at the
  case's 30°, so the absolute angles agree too (checked at t = 0, 1e-10 rad); relative
  angles are compared because a constant reference offset would mean nothing physically.
Measured here (2026-12-14), classical cases: max |Δω| 3e-9 ... 8e-9 pu,
max |Δ(δ_j - δ_1)| 6e-6 ... 1.3e-5°.
A 1 % change of M in ANDES alone gives 1e-3 pu and 1.7°: the tolerances are far from noise.

ANDES's first run generates code into ~/.andes (~10-25 s cold): a session fixture does it
before any simulation; the venv (~60 s cold, needs PyPI) is created on demand, and the tests
are skipped with the reason when it cannot be. Warm run of this file: ~45 s of CPU.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import load_script

from spm_sim.scenario import validate_scenario
from spm_sim.simulator import Simulator
from spm_sim.simulator import run as run_offline
from spm_sim.units import OMEGA_S

log = logging.getLogger(__name__)

T_END = 3.0
OMEGA_TOL_PU = 1e-4
ANGLE_TOL_DEG = 0.1
FAULT30_TRIP = [
    {"t": 0.5, "kind": "bus_fault", "bus": 30, "r": 0.0, "x": 1.0e-4},
    {"t": 0.6, "kind": "fault_clear", "bus": 30},
    {"t": 0.6, "kind": "line_outage", "from_bus": 30, "to_bus": 38},
]
SCENARIO = {
    "name": "andes_crosscheck_classical",
    "case": "case118",
    "dynamics": "case118_dynamics",
    "machine_model": "classical",
    "exciter_input": "none",
    "load_model": {"kind": "impedance"},
    "h": 0.01,
    "dt_control": 0.01,
    "t_end": T_END,
    "controllers": {"default": "none"},
    "solver": {"tol": 1e-10},
    "events": FAULT30_TRIP,
}
ZIP_ZI = {"kind": "zip", "p_z": 0.5, "p_i": 0.5, "p_p": 0.0, "q_z": 0.5, "q_i": 0.5, "q_p": 0.0}
ZIP_P = {"kind": "zip", "p_z": 0.0, "p_i": 0.0, "p_p": 1.0, "q_z": 0.0, "q_i": 0.0, "q_p": 1.0}
# id -> (scenario overrides, oracle). The constant-power case has no fault: the product turns
# constant power into an impedance below v_low (0.7 pu), ANDES's PQ does not in TDS, so that
# case is compared only where every voltage stays above v_low (asserted).
CASES = {
    "Z-fault30-trip-h10ms": ({}, "classical"),
    "Z-fault30-trip-h1/120s": ({"h": 1 / 120, "dt_control": 1 / 120}, "classical"),
    "ZI-fault30-trip-h10ms": ({"load_model": ZIP_ZI}, "classical"),
    "P-trip38-65-h10ms": ({"load_model": ZIP_P, "events": [
        {"t": 0.5, "kind": "line_outage", "from_bus": 38, "to_bus": 65}]}, "classical"),
    # a unit's breaker opens (gen_trip; ANDES: a Toggle on its GENCLS, u -> 0): machine_05,
    # 450 MW at bus 10; no governors, so every speed drifts down together
    "Z-gentrip5-h10ms": ({"events": [{"t": 0.5, "kind": "gen_trip", "machine": 5}]},
                         "classical"),
    # two-axis machines, constant E_fd, against GENROU in its zero-sub-transient limit
    # (andes_env.two_axis_limit_spec, T'' = 0.2 ms); h = 2 ms because the limit comparison
    # keeps an O(h) error after each event (measured: 2.6e-5 pu / 0.043° at h = 2 ms,
    # 1.3e-5 pu / 0.022° at h = 1 ms with T'' = 0.1 ms, 1.2e-4 pu / 0.24° at h = 10 ms)
    "two-axis-Z-fault30-trip-h2ms": ({"machine_model": "two_axis", "h": 0.002,
                                      "dt_control": 0.002}, "two_axis_limit"),
}
ORACLE_TDS = {"tol": 1e-10, "max_iter": 30, "honest": 1, "event_eps": 1e-7}


andes_env = load_script("andes_env")


@pytest.fixture(scope="module", params=list(CASES), ids=list(CASES))
def product_run(request) -> dict:
    overrides, oracle = CASES[request.param]
    sc = validate_scenario({**SCENARIO, **overrides}, Path("<andes-crosscheck>"))
    run = run_offline(sc)
    assert run.diverged is None
    return {"sim": Simulator(sc), "scenario": sc, "t": run.t, "delta": run.delta,
            "omega_pu": run.omega / OMEGA_S, "v_min": float(run.bus_v.min()), "oracle": oracle}


@pytest.fixture(scope="module")
def andes_run(andes_ready, product_run, tmp_path_factory) -> dict:
    sim, sc = product_run["sim"], product_run["scenario"]
    make_spec = {"classical": andes_env.classical_spec,
                 "two_axis_limit": andes_env.two_axis_limit_spec}[product_run["oracle"]]
    spec = make_spec(sim.case, sim.dyn, sc.events, sc.h, sc.t_end, load_model=sc.load_model,
                     **ORACLE_TDS)
    spec["pflow_tol"] = 1e-12
    out = andes_env.run_oracle(spec, tmp_path_factory.mktemp("andes"))
    assert bool(out["converged"]), out["stderr"][-2000:]
    return out


@pytest.fixture(scope="module")
def aligned(product_run, andes_run) -> dict:
    """Both tools at the product's samples t_k, k >= 1 (ANDES's post-event sample if two)."""
    t_p, t_a = product_run["t"][1:], andes_run["t"]
    rows = []
    for tk in t_p:
        near = np.flatnonzero(np.abs(t_a - tk) <= 1e-6)
        assert near.size, f"ANDES has no sample at t={tk}"
        rows.append(near[-1])
    rows = np.array(rows)
    return {
        "t": t_p,
        "omega_p": product_run["omega_pu"][1:],
        "omega_a": andes_run["omega"][rows] - 1.0,
        "delta_p": product_run["delta"][1:],
        "delta_a": andes_run["delta"][rows],
        "H": product_run["sim"].dyn.H,
        "bus": product_run["sim"].dyn.bus,
        "load_model": product_run["scenario"].load_model,
        "v_min": product_run["v_min"],
    }


def _worst(err: np.ndarray, t: np.ndarray, bus: np.ndarray) -> str:
    k, j = np.unravel_index(int(np.argmax(err)), err.shape)
    return f"{err[k, j]:.3g} at t={t[k]:.2f} s, machine {j + 1} (bus {bus[j]})"


def test_same_power_flow(product_run, andes_run):
    pf = product_run["sim"].pf
    assert np.array_equal(andes_run["bus_numbers"], product_run["sim"].bus_numbers)
    assert np.max(np.abs(andes_run["pf_vm"] - pf.vm)) < 1e-10
    assert np.max(np.abs(andes_run["pf_va"] - pf.va)) < 1e-10


def test_loads_are_the_same(product_run, andes_run):
    # ANDES PQ: pq2z = 0 (constant PQ in the power flow), then the product's ZIP split
    # (impedance = all Z) from t = 0
    lm = product_run["scenario"].load_model
    split = ({"p_p": 0, "p_i": 0, "p_z": 1, "q_p": 0, "q_i": 0, "q_z": 1}
             if lm["kind"] == "impedance" else lm)
    keys = ("p_p", "p_i", "p_z", "q_p", "q_i", "q_z")
    assert andes_run["pq_config"].tolist() == [0] + [float(split[k]) for k in keys]
    loads = product_run["sim"].loads
    rows = product_run["sim"].case.bus_rows(andes_run["pq_bus"])
    # converted at the power-flow voltage ...
    assert np.max(np.abs(andes_run["pq_v0"] - loads.v0[rows])) < 1e-10
    # ... to the same equivalents: ANDES Req - jXeq = Ppf/v0^2 - jQpf/v0^2 is the product's
    # (P0 - jQ0)/V0^2 (its Ybus shunt when the loads are all impedance)
    y_andes = andes_run["pq_req"] - 1j * andes_run["pq_xeq"]
    y_product = (loads.p0 - 1j * loads.q0)[rows] / loads.v0[rows] ** 2
    assert np.max(np.abs(y_andes - y_product)) < 1e-10
    others = np.setdiff1d(np.arange(len(loads.p0)), rows)
    assert np.all(loads.p0[others] == 0) and np.all(loads.q0[others] == 0)
    if lm["kind"] == "impedance":
        assert np.max(np.abs(loads.shunt()[rows] - y_andes)) < 1e-10


def test_same_initial_rotor_angles(product_run, andes_run):
    # the same absolute angle in the same network frame: E' behind x'_d (classical, GENCLS);
    # the q-axis, the angle of E_Q = V + j x_q I (two-axis, GENROU)
    assert np.array_equal(andes_run["gen_bus"], product_run["sim"].dyn.bus)
    assert np.max(np.abs(andes_run["delta0"] - product_run["delta"][0])) < 1e-10
    assert np.max(np.abs(andes_run["omega0"] - 1.0)) < 1e-12


def test_case_is_meaningful(aligned):
    # the comparison means something only if the trajectories move well beyond the tolerances
    assert np.max(np.abs(aligned["omega_p"])) > 10 * OMEGA_TOL_PU
    rel = aligned["delta_p"] - aligned["delta_p"][:, :1]
    assert np.rad2deg(np.max(np.abs(rel - rel[0]))) > 50 * ANGLE_TOL_DEG
    # constant-power parts: the product's low-voltage switch to impedance must stay inactive
    lm = aligned["load_model"]
    if lm.get("p_p", 0.0) or lm.get("q_p", 0.0):
        assert aligned["v_min"] > lm.get("v_low", 0.7)


def test_rotor_speeds_match_andes(aligned):
    err = np.abs(aligned["omega_p"] - aligned["omega_a"])
    log.info("max |Δω| = %s pu", _worst(err, aligned["t"], aligned["bus"]))
    print(f"max |Δω| (pu) = {_worst(err, aligned['t'], aligned['bus'])}")
    assert err.max() <= OMEGA_TOL_PU, _worst(err, aligned["t"], aligned["bus"])


def test_rotor_angles_relative_to_machine_1_match_andes(aligned):
    rel_p = aligned["delta_p"] - aligned["delta_p"][:, :1]
    rel_a = aligned["delta_a"] - aligned["delta_a"][:, :1]
    err = np.rad2deg(np.abs(rel_p - rel_a))
    print(f"max |Δ(δ_j - δ_1)| (deg) = {_worst(err, aligned['t'], aligned['bus'])}")
    assert err.max() <= ANGLE_TOL_DEG, _worst(err, aligned["t"], aligned["bus"])


def test_rotor_angles_relative_to_centre_of_inertia_match_andes(aligned):
    h = aligned["H"]

    def coi(d: np.ndarray) -> np.ndarray:
        return d - (d @ h / h.sum())[:, None]

    err = np.rad2deg(np.abs(coi(aligned["delta_p"]) - coi(aligned["delta_a"])))
    print(f"max |Δ(δ_j - δ_COI)| (deg) = {_worst(err, aligned['t'], aligned['bus'])}")
    assert err.max() <= ANGLE_TOL_DEG, _worst(err, aligned["t"], aligned["bus"])
    assert math.isfinite(err.max())
