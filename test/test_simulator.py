"""Simulator core: initialization, flat runs, oracles on a single-machine case, trapezoid
order, divergence reporting, saved results (case118 and test/data/smib)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from spm_analysis.figures import plot_run
from spm_sim.case import load_case, write_case_dir
from spm_sim.dynamics import load_dynamics
from spm_sim.paths import config_dir
from spm_sim.scenario import load_scenario, validate_scenario
from spm_sim.simulator import SimulationDiverged, Simulator, run
from spm_sim.trajectory import Trajectory
from spm_sim.units import OMEGA_S

DATA = Path(__file__).parent / "data"


def smib_scenario(tmp: Path | None = None, **over) -> object:
    doc = {"name": "smib", "case": "smib", "dynamics": "smib_dynamics.yaml",
           "machine_model": "classical", "exciter_input": "none", "h": 0.01,
           "dt_control": 0.01, "t_end": 1.0, "events": []}
    doc.update(over)
    return validate_scenario(doc, (tmp or DATA) / "scenario.yaml")


def case118(**over):
    return load_scenario("s2_fault_bus1").with_(**over)


# -- initialization --------------------------------------------------------------------
@pytest.mark.parametrize("model", ["two_axis", "classical"])
def test_initial_pe_qe_equal_power_flow_injections(model):
    sim = Simulator(case118(machine_model=model, exciter_input="none"))
    meas = sim.measurements()
    rows = sim.dyn.gen_rows
    assert np.max(np.abs(meas.p_e - sim.pf.pg[rows])) < 1e-10
    assert np.max(np.abs(meas.q_e - sim.pf.qg[rows])) < 1e-10
    assert np.max(np.abs(meas.v_t - sim.pf.vm[sim.case.bus_rows(sim.machine_buses)])) < 1e-12
    assert sim.initial_mismatch < 1e-10  # every derivative and current mismatch ~ 0


def test_dynamic_data_covers_all_units_with_saliency():
    case = load_case("case118")
    dyn = load_dynamics("case118_dynamics", case)
    assert len(dyn) == 54
    gens = np.array(dyn.exciter) == "AC4C"
    assert gens.sum() == 19 and (np.array(dyn.exciter) == "DC1C").sum() == 35
    assert np.all(case.gen["PG"][dyn.gen_rows][gens] > 0)
    assert np.all(dyn.xd_p != dyn.xq_p)  # transient saliency on every unit
    assert np.all((dyn.xd_p < dyn.xd) & (dyn.xq_p < dyn.xq))
    # system base: x scales with 100/MVA, H with MVA/100
    j = 29  # slack unit, 610 MVA F16 set
    assert dyn.xd_p[j] == pytest.approx(0.27 * 100 / dyn.mva[j])
    assert dyn.H[j] == pytest.approx(2.63 * dyn.mva[j] / 100)


def test_two_axis_init_d_axis_sign():
    """Paper's axis: V_d = -V sin(δ-θ); with x_q I lagging, E'_d = -(x_q - x'_q) I_q."""
    sim = Simulator(case118(exciter_input="none"))
    m = sim.m
    meas = sim.measurements()
    vd = -meas.v_t * np.sin(meas.delta_rel)
    vq = meas.v_t * np.cos(meas.delta_rel)
    ed, eq = sim.x[2 * m:3 * m], sim.x[3 * m:4 * m]
    xd_p, xq_p = sim.machines.xdp, sim.machines.xqp
    pe = ed * vq / xq_p - eq * vd / xd_p - (xd_p - xq_p) / (xd_p * xq_p) * vd * vq  # eq. (1)
    qe = ed * vd / xq_p + eq * vq / xd_p - vd**2 / xq_p - vq**2 / xd_p
    assert np.max(np.abs(pe - meas.p_e)) < 1e-10
    assert np.max(np.abs(qe - meas.q_e)) < 1e-10


@pytest.mark.parametrize(("model", "exc"), [("classical", "none"), ("two_axis", "avr_summing"),
                                            ("two_axis", "direct_efd")])
def test_flat_run_stays_flat_20s(model, exc):
    sim = Simulator(case118(machine_model=model, exciter_input=exc, events=[], t_end=20.0))
    v0, _ = sim.bus_voltages()
    v0 = v0.copy()
    m = sim.m
    while not sim.done:
        sim.advance(np.zeros(m))
    assert np.max(np.abs(sim.x[m:2 * m])) / OMEGA_S < 1e-8
    assert np.max(np.abs(sim.bus_voltages()[0] - v0)) < 1e-8
    assert sim.t == pytest.approx(20.0)


def test_flat_run_with_zip_loads():
    lm = {"kind": "zip", "p_z": 0.4, "p_i": 0.3, "p_p": 0.3, "q_z": 0.4, "q_i": 0.3, "q_p": 0.3}
    sim = Simulator(case118(load_model=lm, events=[], t_end=2.0))
    v0 = sim.bus_voltages()[0].copy()
    while not sim.done:
        sim.advance(np.zeros(sim.m))
    assert np.max(np.abs(sim.bus_voltages()[0] - v0)) < 1e-8


def test_jacobian_matches_finite_differences():
    sim = Simulator(case118(load_model={"kind": "zip", "p_z": 0.5, "p_i": 0.2, "p_p": 0.3,
                                        "q_z": 0.5, "q_i": 0.2, "q_p": 0.3}))
    rng = np.random.default_rng(1)
    x = sim.x + 0.02 * rng.standard_normal(sim.x.size)
    y = sim.y + 0.01 * rng.standard_normal(sim.y.size)
    model = sim.model
    a = model.jacobian(x, y).tocsc()
    nx = model.nx
    cols = rng.choice(nx + model.ny, size=60, replace=False)
    for c in cols:
        dz = np.zeros(nx + model.ny)
        dz[c] = 1e-7
        fp, gp = model.residual(x + dz[:nx], y + dz[nx:])
        fm, gm = model.residual(x - dz[:nx], y - dz[nx:])
        fd = np.concatenate([fp - fm, gp - gm]) / 2e-7
        col = a[:, c].toarray().ravel()
        assert np.max(np.abs(fd - col)) < 1e-5 * max(1.0, np.max(np.abs(col))), c


# -- oracles on the single-machine case ------------------------------------------------
def test_smib_swing_frequency_matches_linearization():
    """Classical machine against a stiff bus: after a 10 % load drop the rotor oscillates at
    ω_n = sqrt(ω_s K_s / (2H)), K_s = dP_e/dδ of the hand-reduced post-event network."""
    sc = smib_scenario(h=0.002, dt_control=0.002, t_end=3.0,
                       events=[{"t": 0.1, "kind": "load_shed", "bus": 2, "fraction": 0.1}])
    sim = Simulator(sc)
    e1 = sim.x[3 * sim.m + 0]  # |E'| of machine 0 (classical: E'_q = |E'|, E'_d = 0)
    e3 = sim.x[3 * sim.m + 1]
    d3 = sim.x[1]
    v2 = sim.pf.vm[1]
    yl = 0.9 * (0.10 - 0.02j) / v2**2
    # nodes: internal 1', bus1, bus2, bus3, internal 3'; eliminate the buses
    y = np.zeros((5, 5), complex)

    def link(a, b, x):
        y[a, a] += 1 / (1j * x)
        y[b, b] += 1 / (1j * x)
        y[a, b] -= 1 / (1j * x)
        y[b, a] -= 1 / (1j * x)

    link(0, 1, 0.25)
    link(1, 2, 0.1)
    link(2, 3, 0.2)
    link(3, 4, 0.001)
    y[2, 2] += yl
    keep, elim = [0, 4], [1, 2, 3]
    yr = y[np.ix_(keep, keep)] - y[np.ix_(keep, elim)] @ np.linalg.solve(
        y[np.ix_(elim, elim)], y[np.ix_(elim, keep)])

    def pe(d):
        e = np.array([e1 * np.exp(1j * d), e3 * np.exp(1j * d3)])
        return (e * np.conj(yr @ e))[0].real

    pm = sim.init.pm[0]
    lo, hi = d3, d3 + 1.5
    for _ in range(80):  # bisection for the post-event equilibrium
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if pe(mid) < pm else (lo, mid)
    ks = (pe(lo + 1e-6) - pe(lo - 1e-6)) / 2e-6
    f_expected = math.sqrt(OMEGA_S * ks / (2 * sim.machines.H[0])) / (2 * math.pi)
    w = []
    while not sim.done:
        sim.advance(np.zeros(sim.m))
        w.append((sim.t, sim.x[sim.m]))
    t, om = np.array(w).T
    s = np.flatnonzero((om[:-1] < 0) & (om[1:] >= 0) & (t[:-1] > 0.2))
    tc = t[s] - om[s] * (t[s + 1] - t[s]) / (om[s + 1] - om[s])
    f_sim = (len(tc) - 1) / (tc[-1] - tc[0])
    assert f_sim == pytest.approx(f_expected, rel=2e-3)


def test_smib_transient_field_time_constant(tmp_path):
    """Rotor held (huge H), no q-axis circuit: a step of E_fd gives E'_q an exponential with
    T' = T'_d0 (x'_d + X)/(x_d + X) and gain (x'_d + X)/(x_d + X) (Sauer-Pai 1998, Ch. 7)."""
    case = load_case(DATA / "smib")
    bus = np.column_stack([case.bus[c] for c in ("BUS_I", "BUS_TYPE", "PD", "QD", "GS", "BS",
                                                  "BUS_AREA", "VM", "VA", "BASE_KV", "ZONE",
                                                  "VMAX", "VMIN")])
    bus[:, 2:4] = 0.0  # no load: a lossless reactive Thevenin equivalent
    gen = np.column_stack([case.gen[c] for c in ("GEN_BUS", "PG", "QG", "QMAX", "QMIN", "VG",
                                                  "MBASE", "GEN_STATUS", "PMAX", "PMIN")])
    br = np.column_stack([case.branch[c] for c in ("F_BUS", "T_BUS", "BR_R", "BR_X", "BR_B",
                                                    "RATE_A", "RATE_B", "RATE_C", "TAP",
                                                    "SHIFT", "BR_STATUS")])
    write_case_dir(tmp_path / "smib", base_mva=100, bus=bus, gen=gen, branch=br, name="smib0",
                   source="test")
    dyn = {"units": [
        {"gen": 0, "mva": 100, "xd": 1.6, "xq": 1.5, "xd_p": 0.25, "xq_p": 1.5, "Td0_p": 6.0,
         "Tq0_p": 0.5, "H": 1e7, "D": 0.0},
        {"gen": 1, "mva": 100, "xd": 0.002, "xq": 0.001, "xd_p": 0.001, "xq_p": 0.001,
         "Td0_p": 1e7, "Tq0_p": 1e7, "H": 1e7, "D": 0.0}]}
    (tmp_path / "dyn.yaml").write_text(yaml.safe_dump(dyn))
    sc = smib_scenario(tmp_path, case=str(tmp_path / "smib"), dynamics=str(tmp_path / "dyn.yaml"),
                       machine_model="two_axis", exciter_input="direct_efd", t_end=4.0)
    sim = Simulator(sc)
    eq0 = sim.x[3 * sim.m]
    x_th = 0.1 + 0.2 + 0.001
    tau = 6.0 * (0.25 + x_th) / (1.6 + x_th)
    gain = 0.1 * (0.25 + x_th) / (1.6 + x_th)
    u = np.array([0.1, 0.0])
    while not sim.done:
        sim.advance(u)
        if abs(sim.t % 1.0) < 1e-9 or abs(sim.t % 1.0 - 1.0) < 1e-9:
            expected = eq0 + gain * (1 - math.exp(-sim.t / tau))
            assert sim.x[3 * sim.m] == pytest.approx(expected, abs=2e-6)


def test_divergence_is_reported_with_time_and_machine():
    sc = smib_scenario(t_end=3.0, events=[{"t": 0.1, "kind": "bus_fault", "bus": 2},
                                          {"t": 2.5, "kind": "fault_clear", "bus": 2}])
    sim = Simulator(sc)
    with pytest.raises(SimulationDiverged) as info:
        while not sim.done:
            sim.advance(np.zeros(sim.m))
    exc = info.value
    assert 0.1 < exc.t < 2.5
    assert exc.machines[0] == 0
    assert "synchronism" in exc.reason
    res = run(sc)
    assert res.diverged is not None and res.diverged["machines"][0] == 0
    assert np.all(np.isfinite(res.omega))


# -- events ----------------------------------------------------------------------------
def test_event_inside_a_step_is_applied_at_its_time():
    ev = [{"t": 0.105, "kind": "line_outage", "from_bus": 2, "to_bus": 3}]
    coarse = run(smib_scenario(h=0.01, dt_control=0.01, events=ev))
    fine = run(smib_scenario(h=0.005, dt_control=0.01, events=ev))
    assert coarse.events[0].t == pytest.approx(0.105)
    # both O(h^2)-close to each other, far closer than a 5 ms shift of the event would give
    shifted = run(smib_scenario(h=0.005, dt_control=0.01, events=[{**ev[0], "t": 0.11}]))
    err = np.max(np.abs(coarse.delta[:, 0] - fine.delta[:, 0]))
    err_shift = np.max(np.abs(shifted.delta[:, 0] - fine.delta[:, 0]))
    assert err < 0.1 * err_shift


def test_fault_voltage_and_clearing_on_case118():
    sim = Simulator(case118(exciter_input="none", t_end=1.0))
    b = sim.case.bus_index[1]
    volts = {}
    while not sim.done:
        sim.advance(np.zeros(sim.m))
        volts[round(sim.t, 2)] = sim.bus_voltages()[0][b]
    assert volts[0.19] > 0.9
    assert volts[0.2] < 0.01 and volts[0.44] < 0.01  # bolted fault (x = 1e-4 pu)
    assert volts[0.45] > 0.8  # cleared at 0.45 s, result at the sample is post-event
    assert sim.active_event() == ""


def test_the_outputs_and_disturbances_read_are_those_of_the_present_state():
    """measurements() and snapshot() share one computation of the outputs per state, and
    active_event() one per network: each is recomputed after the state or network changed
    (a self-consistency test against the model's own outputs)."""
    sim = Simulator(case118(exciter_input="none", t_end=0.5))
    seen = {}
    while not sim.done:
        first, snap = sim.measurements(), sim.snapshot()
        fresh = sim.model.outputs(sim.x, sim.y)
        assert np.array_equal(first.p_e, fresh["pe"]) and np.array_equal(snap.p_e, fresh["pe"])
        assert np.array_equal(snap.e_fd, fresh["efd"]) and np.array_equal(first.v_t, fresh["vt"])
        seen[round(sim.t, 2)] = sim.active_event()
        sim.advance(np.full(sim.m, 0.01))
    assert seen[0.19] == "" and seen[0.2] == seen[0.44] == "bus_fault@1" and seen[0.45] == ""


def test_trapezoid_error_shrinks_fourfold_when_h_halves():
    def om(h):
        r = run(case118(exciter_input="none", h=h, dt_control=0.01, t_end=1.0))
        return np.concatenate([r.omega, r.bus_v], axis=1)

    ref = om(0.000625)
    e1 = np.max(np.abs(om(0.01) - ref))
    e2 = np.max(np.abs(om(0.005) - ref))
    assert 3.0 < e1 / e2 < 5.0


# -- trajectories ------------------------------------------------------------------------
def test_trajectory_save_load_and_plot(tmp_path):
    res = run(smib_scenario(events=[{"t": 0.1, "kind": "load_shed", "bus": 2,
                                     "fraction": 0.5}]))
    assert res.t.shape == (101,) and res.omega.shape == (101, 2) and res.bus_v.shape == (101, 3)
    path = res.save(tmp_path / "run")
    back = Trajectory.load(path)
    assert np.array_equal(back.delta, res.delta)
    assert np.array_equal(back.v_t, res.v_t) and back.active_event == res.active_event
    assert back.scenario_name == "smib" and back.events == res.events
    assert (tmp_path / "run.json").is_file()
    pngs = plot_run(back, tmp_path / "figures")
    assert len(pngs) == 4 and all(png.stat().st_size > 10_000 for png in pngs)


def test_solver_memory_is_bounded():
    sim = Simulator(case118(exciter_input="none", t_end=1.0))
    while not sim.done:
        sim.advance(np.zeros(sim.m))
    assert len(sim.solver._hist) <= 2


def test_units_sharing_a_bus_split_the_injection(tmp_path):
    """Two units at bus 1: each gets its own P (gen table) and a Q share in proportion to its
    reactive range (MATPOWER pfsoln rule); the sum equals the bus injection and t=0 is flat."""
    case = load_case(DATA / "smib")
    names = ("GEN_BUS", "PG", "QG", "QMAX", "QMIN", "VG", "MBASE", "GEN_STATUS", "PMAX", "PMIN")
    gen = np.column_stack([case.gen[c] for c in names])
    gen = np.vstack([gen[:1], gen])
    gen[0, 1], gen[1, 1] = 30.0, 50.0  # 80 MW split 30/50
    gen[0, 3], gen[0, 4] = 50.0, -50.0  # reactive range 100 vs 200
    bus = np.column_stack([case.bus[c] for c in ("BUS_I", "BUS_TYPE", "PD", "QD", "GS", "BS",
                                                  "BUS_AREA", "VM", "VA", "BASE_KV", "ZONE",
                                                  "VMAX", "VMIN")])
    br = np.column_stack([case.branch[c] for c in ("F_BUS", "T_BUS", "BR_R", "BR_X", "BR_B",
                                                    "RATE_A", "RATE_B", "RATE_C", "TAP",
                                                    "SHIFT", "BR_STATUS")])
    write_case_dir(tmp_path / "two", base_mva=100, bus=bus, gen=gen, branch=br, name="two",
                   source="test")
    dyn = yaml.safe_load((DATA / "smib_dynamics.yaml").read_text())
    dyn["units"] = [{**dyn["units"][0], "gen": 0}, {**dyn["units"][0], "gen": 1},
                    {**dyn["units"][1], "gen": 2, "bus": 3}]
    (tmp_path / "dyn.yaml").write_text(yaml.safe_dump(dyn))
    sc = smib_scenario(tmp_path, case=str(tmp_path / "two"), dynamics=str(tmp_path / "dyn.yaml"),
                       machine_model="two_axis", t_end=1.0)
    sim = Simulator(sc)
    meas = sim.measurements()
    assert meas.p_e[:2] == pytest.approx([0.3, 0.5], abs=1e-10)
    assert meas.q_e[1] == pytest.approx(2 * meas.q_e[0], abs=1e-10)
    single = Simulator(smib_scenario(machine_model="two_axis"))
    assert meas.q_e[:2].sum() == pytest.approx(single.measurements().q_e[0], abs=1e-9)
    while not sim.done:
        sim.advance(np.zeros(sim.m))
    assert np.max(np.abs(sim.x[sim.m:2 * sim.m])) < 1e-8


def test_line_restore_returns_the_original_network():
    ev = [{"t": 0.1, "kind": "line_outage", "from_bus": 2, "to_bus": 3, "circuit": 2},
          {"t": 0.5, "kind": "line_restore", "from_bus": 2, "to_bus": 3, "circuit": 2}]
    sim = Simulator(smib_scenario(events=ev))
    y0 = sim.net.ybus().toarray()
    outs = []
    while not sim.done:
        sim.advance(np.zeros(sim.m))
        outs.append(sim.active_event())
    assert "line_out@2-3" in outs[20]
    assert outs[-1] == ""
    assert np.allclose(sim.net.ybus().toarray(), y0)


def test_advance_after_divergence_is_refused():
    sc = smib_scenario(t_end=3.0, events=[{"t": 0.1, "kind": "bus_fault", "bus": 2}])
    sim = Simulator(sc)
    with pytest.raises(SimulationDiverged):
        while not sim.done:
            sim.advance(np.zeros(sim.m))
    assert np.all(np.isfinite(sim.measurements().omega))  # last good state, no NaN
    with pytest.raises(RuntimeError, match="diverged"):
        sim.advance(np.zeros(sim.m))


def _smib_with_exciter(tmp_path: Path, kind: str) -> object:
    dyn = yaml.safe_load((DATA / "smib_dynamics.yaml").read_text())
    shipped = yaml.safe_load((config_dir() / "case118_dynamics.yaml").read_text())
    dyn["exciter_sets"] = shipped["exciter_sets"]
    dyn["units"][0].update(exciter=kind, exciter_set="ieee421_5_2016_sample")
    (tmp_path / "dyn.yaml").write_text(yaml.safe_dump(dyn))
    return smib_scenario(tmp_path, dynamics=str(tmp_path / "dyn.yaml"), case=str(DATA / "smib"),
                         machine_model="two_axis", exciter_input="avr_summing", t_end=2.0)


@pytest.mark.parametrize("kind", ["DC1C", "AC4C"])
def test_exciter_limits_entered_and_left_within_steps(tmp_path, kind):
    """A ±0.4 pu square wave at the summing junction drives the regulator into both
    non-windup limits and out again many times; every step converges, the limited state
    never leaves its box, and the trajectory converges as h shrinks (projected trapezoid:
    first order through limit entries and exits, measured E_fd error ratio 3.6 (DC1C) and
    36 (AC4C) for h / 4)."""
    sc = _smib_with_exciter(tmp_path, kind)

    def go(h):
        sim = Simulator(sc.with_(h=h, dt_control=0.01))
        grp = sim.model.groups[0]
        sim.model.begin_step(sim.x, sim.y)
        lo, hi = (lim[grp.offset: grp.offset + grp.bank.n_states] for lim in sim.model._limits)
        limited = np.isfinite(lo) | np.isfinite(hi)
        out, hits = [], np.zeros(2)
        while not sim.done:
            u = np.array([0.4 if (sim.t // 0.5) % 2 else -0.4, 0.0])
            sim.advance(u)
            xs = sim.x[grp.offset: grp.offset + grp.bank.n_states]
            assert np.all(xs >= lo - 1e-12) and np.all(xs <= hi + 1e-12)
            hits += [np.any(xs[limited] <= lo[limited]), np.any(xs[limited] >= hi[limited])]
            out.append(np.r_[sim.measurements().e_fd[0], sim.x[3 * sim.m]])
        return np.array(out), hits

    coarse, hits = go(0.01)
    assert hits[0] > 10 and hits[1] > 10  # both limits reached repeatedly
    mid, _ = go(0.0025)
    fine, _ = go(0.000625)
    e_coarse = np.max(np.abs(coarse - fine), axis=0)
    e_mid = np.max(np.abs(mid - fine), axis=0)
    assert e_mid[0] < 0.5 * e_coarse[0]  # E_fd: at least first order as h shrinks
    assert e_mid[1] < e_coarse[1] and e_coarse[1] < 5e-3  # E'_q
