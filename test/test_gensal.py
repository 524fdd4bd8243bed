"""PSS/E GENSAL salient-pole machines from a dyr file (spm_sim.genrou's salient units) against
two oracles that do not share the product's machine code:

- Saturated: a reference implementation in this file of GENSAL's equations as OpenIPSL writes
  them (OpenIPSL.Electrical.Machines.PSSE.GENSAL, checked by its authors against PSS/E:
  saturation on the d-axis only, S_e(E'_q) E'_q in X_ad I_fd), its own initialization, power
  flow and network, integrated by scipy's Radau at tight tolerance: a single GENSAL feeding a
  constant-impedance load through a line, a fault at the load bus. The comparison also shows
  it tells the saturation's argument apart: the reference with S_e(ψ''_d) ψ''_d (GENROU's
  d-axis form) is far outside the tolerance.
- Unsaturated: ANDES 2.0 has no GENSAL (its dyr reader maps one to GENROU with x'_q = x'_d);
  without saturation a GENSAL is GENROU with x'_q = x_q (spm_sim.genrou's docstring), which
  ANDES simulates. Kundur's four GENROU become GENSAL (their T'_q0 and X'_q left out) with
  its EXDC2 exciters and TGOV1 governors; ANDES reads the same system with GENROU records of
  x'_q = x_q: the time domain within 1e-5 pu / 0.01 deg, the eigenvalues one to one (ANDES
  has one more per machine: its e'_d, decoupled, at -1/T'_q0).

Under CI (CI=true) an oracle that cannot run is a failure; elsewhere the ANDES tests skip.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import load_script
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve
from test_andes_eig import paired
from test_andes_eig_dyr import dyr_scenario, eig_oracle
from test_case_readers import dyr_run_against_andes
from test_genrou import DC_EXCITER, assert_jacobian_is_exact, write_case

from spm_sim.psse_dyr import read_dyr
from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator
from spm_sim.simulator import run as run_offline
from spm_sim.small_signal import linearize, modal_analysis
from spm_sim.units import OMEGA_S

# Td10 Td20 Tq20 H D xd xq xd1 xd2 xl S10 S12 (PSS/E order; on its 100 MVA base)
GENSAL = dict(Td10=5.0, Td20=0.05, Tq20=0.08, H=4.0, D=0.5, xd=1.8, xq=1.1, xd1=0.35,
              xd2=0.25, xl=0.15, S10=0.12, S12=0.45)
RA = 0.003
# the two-bus system: line 1-2 (R, X, B total), the load at bus 2 (MW, Mvar), V_1
LINE_R, LINE_X, LINE_B = 0.01, 0.1, 0.02
LOAD_P, LOAD_Q, V1 = 80.0, 30.0, 1.02
FAULT_X, T_FAULT, T_CLEAR, T_END = 0.05, 0.2, 0.3, 3.0

# ZSORCE = r_a + j x''_d (PSS/E), MBASE 100
GENERATOR = (f"1,'1', 0.0, 0.0, 99.0, -99.0, {V1}, 0, 100.0, {RA},{GENSAL['xd2']}, 0,0, 1.0, 1, "
             "100.0, 999.0, 0.0, 1, 1.0")
RAW = f"""0, 100.0, 33, 0, 1, 60.0 / GENSAL island
 one GENSAL, a line, a load
 test_gensal.py
1,'GEN', 138.0,3,1,1,1,{V1},0.0
2,'LOAD', 138.0,1,1,1,1,1.00,0.0
0 / end of bus
2,'1',1,1,1, {LOAD_P}, {LOAD_Q}, 0.0, 0.0, 0.0, 0.0, 1
0 / end of load
0 / end of fixed shunt
{GENERATOR}
0 / end of generator
1, 2,'1', {LINE_R}, {LINE_X}, {LINE_B}, 100, 100, 0, 0,0,0,0, 1, 1, 0, 1, 1.0
0 / end of branch
""" + "".join(f"0 / end of {what}\n" for what in (
    "transformer", "area", "two-terminal dc", "vsc dc", "impedance correction",
    "multi-terminal dc", "multi-section line", "zone", "inter-area transfer", "owner", "facts",
    "switched shunt", "gne")) + "Q\n"


def gensal_record(bus: int, p: dict[str, float]) -> str:
    order = ("Td10", "Td20", "Tq20", "H", "D", "xd", "xq", "xd1", "xd2", "xl", "S10", "S12")
    return f"{bus} 'GENSAL' 1 " + " ".join(repr(p[k]) for k in order) + " /\n"


def write_island(tmp_path, h: float = 0.01) -> object:
    tmp_path.mkdir(parents=True, exist_ok=True)
    (tmp_path / "island.raw").write_text(RAW)
    (tmp_path / "island.dyr").write_text(gensal_record(1, GENSAL))
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({
        "name": "gensal_island", "case": {"raw": "island.raw", "dyr": "island.dyr"},
        "dynamics": "dyr", "load_model": {"kind": "impedance"}, "h": h,
        "dt_control": h, "t_end": T_END, "solver": {"tol": 1e-12},
        "controllers": {"default": "none"},
        "events": [{"t": T_FAULT, "kind": "bus_fault", "bus": 2, "r": 0.0, "x": FAULT_X},
                   {"t": T_CLEAR, "kind": "fault_clear", "bus": 2}]}))
    return load_scenario(tmp_path / "s.yaml")


# --------------------------------------------------- the reference implementation (OpenIPSL)
def saturation(s10: float, s12: float):
    """PSS/E's quadratic S_e(x) = B (x - A)^2 / x through S_e(1.0) = S10, S_e(1.2) = S12."""
    r = np.sqrt(1.2 * s12 / s10)  # (1.2 - A) / (1 - A)
    a = (1.2 - r) / (1.0 - r)
    b = s10 / (1.0 - a) ** 2
    return lambda x: b * (x - a) ** 2 / x if x > a else 0.0


def reference_run(t_eval: np.ndarray, sat_argument: str = "eq_p") -> dict[str, np.ndarray]:
    """The island integrated from OpenIPSL's GENSAL equations. States δ (rad), ω (rad/s off
    synchronous), E'_q, ψ_kd, ψ''_q; d-q from a network phasor X by x_d + j x_q =
    X e^{-j(δ - π/2)}; the stator V = E'' - (r_a + j x''_d) I with E'' = ψ''_q + j ψ''_d in
    d-q. sat_argument "psi2d": saturation as S_e(ψ''_d) ψ''_d instead (not GENSAL)."""
    p = GENSAL
    se = saturation(p["S10"], p["S12"])
    k1 = (p["xd1"] - p["xd2"]) * (p["xd"] - p["xd1"]) / (p["xd1"] - p["xl"]) ** 2
    k3 = (p["xd2"] - p["xl"]) / (p["xd1"] - p["xl"])
    k4 = (p["xd1"] - p["xd2"]) / (p["xd1"] - p["xl"])
    z = RA + 1j * p["xd2"]
    y_line = 1.0 / (LINE_R + 1j * LINE_X)
    y_bus = np.array([[y_line + 0.5j * LINE_B, -y_line], [-y_line, y_line + 0.5j * LINE_B]])
    s_load = (LOAD_P + 1j * LOAD_Q) / 100.0

    def mismatch(v2):  # the power flow: bus 2's load, bus 1 the slack at V1
        v = np.array([V1, v2[0] + 1j * v2[1]])
        err = v[1] * np.conj(y_bus[1] @ v) + s_load
        return [err.real, err.imag]
    sol = fsolve(mismatch, [1.0, 0.0], xtol=1e-14)
    v = np.array([V1, sol[0] + 1j * sol[1]])
    y_load = np.conj(s_load) / abs(v[1]) ** 2  # constant impedance at the flow's voltage
    i1 = y_bus[0] @ v  # injected by the machine
    psi_net = v[0] + z * i1
    delta0 = np.angle(psi_net + 1j * (p["xq"] - p["xd2"]) * i1)
    rot = np.exp(-1j * (delta0 - np.pi / 2))
    i_dq, psi_dq = i1 * rot, psi_net * rot
    i_d, i_q, psi2q, psi2d = i_dq.real, i_dq.imag, psi_dq.real, psi_dq.imag
    eq0 = psi2d + (p["xd1"] - p["xd2"]) * i_d
    kd0 = eq0 - (p["xd1"] - p["xl"]) * i_d
    assert abs(psi2q - (p["xq"] - p["xd2"]) * i_q) < 1e-12  # δ puts E_Q on the q-axis
    sat_of = (lambda eq, p2d: se(eq) * eq) if sat_argument == "eq_p" else (
        lambda eq, p2d: se(p2d) * p2d)
    efd = eq0 + sat_of(eq0, psi2d) + (p["xd"] - p["xd1"]) * i_d
    tm = psi2d * i_q + psi2q * i_d

    def rhs_with(y_fault: complex):
        y_net = y_bus + np.diag([1.0 / z, y_load + y_fault])

        def rhs(_t, x):
            delta, omega, eq, kd, p2q = x
            p2d = k3 * eq + k4 * kd
            e_net = (p2q + 1j * p2d) * np.exp(1j * (delta - np.pi / 2))
            v_net = np.linalg.solve(y_net, np.array([e_net / z, 0.0]))
            idq = (e_net - v_net[0]) / z * np.exp(-1j * (delta - np.pi / 2))
            i_d, i_q = idq.real, idq.imag
            ifd = k1 * (eq - kd - (p["xd1"] - p["xl"]) * i_d) + (p["xd"] - p["xd1"]) * i_d \
                + eq + sat_of(eq, p2d)
            te = p2d * i_q + p2q * i_d
            return [omega, OMEGA_S / (2 * p["H"]) * (tm - te - p["D"] * omega / OMEGA_S),
                    (efd - ifd) / p["Td10"], (eq - kd - (p["xd1"] - p["xl"]) * i_d) / p["Td20"],
                    (-p2q + (p["xq"] - p["xd2"]) * i_q) / p["Tq20"]]
        return rhs

    x = np.array([delta0, 0.0, eq0, kd0, psi2q])
    out = []
    for t0, t1, y_f in ((0.0, T_FAULT, 0.0), (T_FAULT, T_CLEAR, 1.0 / (1j * FAULT_X)),
                        (T_CLEAR, T_END, 0.0)):
        inside = t_eval[(t_eval >= t0 - 1e-12) & (t_eval < t1 - 1e-12)]
        r = solve_ivp(rhs_with(y_f), (t0, t1), x, method="Radau", rtol=1e-11, atol=1e-12,
                      dense_output=True)
        assert r.success, r.message
        out.append(r.sol(inside) if inside.size else np.zeros((5, 0)))
        x = r.y[:, -1]
    traj = np.concatenate([*out, x[:, None]], axis=1)
    return {"delta": traj[0], "omega": traj[1], "eq_p": traj[2], "efd": efd,
            "eq_p0": eq0, "psi_kd0": kd0, "psi2q0": psi2q}


@pytest.fixture(scope="module")
def andes_cases(andes_ready):
    return load_script("andes_pf_oracle").andes_case_dir()


# --------------------------------------------------------------------------------- tests
def test_gensal_initial_state_is_steady_and_the_jacobian_is_exact(tmp_path):
    sim = Simulator(write_island(tmp_path))
    model = sim.model
    assert model.genrou and model.mach.salient.tolist() == [True]
    assert sim.initial_mismatch < 1e-10
    assert np.max(np.abs(model.residual(sim.x, sim.y)[0])) < 1e-12  # steady
    ref = reference_run(np.array([0.0]))
    m = sim.m  # the reference's own initialization: E'_q, ψ_kd, ψ''_q, E_fd
    assert sim.x[3 * m] == pytest.approx(ref["eq_p0"], abs=1e-10)
    assert sim.x[4 * m] == pytest.approx(ref["psi_kd0"], abs=1e-10)
    assert sim.x[2 * m] == 0.0  # no q-axis transient winding
    gq1 = (GENSAL["xd2"] - GENSAL["xl"]) / (GENSAL["xq"] - GENSAL["xl"])
    assert (1.0 - gq1) * sim.x[5 * m] == pytest.approx(ref["psi2q0"], abs=1e-10)
    assert sim.init.efd[0] == pytest.approx(ref["efd"], abs=1e-10)
    rng = np.random.default_rng(5)
    x = sim.x + 1e-2 * rng.standard_normal(model.nx)
    y = sim.y + 1e-2 * rng.standard_normal(model.ny)
    assert model.stator(x, y).se[0] > 0.0  # saturated: its terms are in the comparison
    assert_jacobian_is_exact(model, x, y)


def test_saturated_gensal_equals_its_reference_implementation(tmp_path):
    """Within 1e-7 pu and 0.005 deg at h = 1 ms; what remains is the implicit trapezoid's
    own error (it falls fourfold from h = 2 ms: second order)."""
    err = {}
    for h in (0.002, 0.001):
        run = run_offline(write_island(tmp_path / f"h{h:g}", h))
        assert run.diverged is None
        ref = reference_run(run.t)
        err[h] = (np.max(np.abs(run.omega[:, 0] - ref["omega"])) / OMEGA_S,
                  np.rad2deg(np.max(np.abs(run.delta[:, 0] - ref["delta"]))))
        print(f"GENSAL island, h = {h * 1e3:g} ms: max |d omega| {err[h][0]:.1e} pu, max "
              f"|d delta| {err[h][1]:.1e} deg")
    wrong = reference_run(run.t, "psi2d")
    d_wrong = np.max(np.abs(run.omega[:, 0] - wrong["omega"])) / OMEGA_S
    print(f"  against S_e(psi''_d) psi''_d: {d_wrong:.1e} pu")
    # the fault moves the machine well beyond the tolerances, and the saturation's argument
    # matters at that size
    assert np.ptp(run.omega) / OMEGA_S > 1e-2
    assert err[0.001][0] < 1e-7 and err[0.001][1] < 0.005
    assert 3.0 < err[0.002][0] / err[0.001][0] < 5.0
    assert d_wrong > 1000 * err[0.001][0]


# ------------------------------------------------------------- ANDES, without saturation
def kundur_as_gensal(andes_cases, tmp_path) -> tuple:
    """Kundur's dyr with its GENROU as GENSAL (ours) and as GENROU with x'_q = x_q (ANDES's),
    the EXDC2 and TGOV1 records in both."""
    ours, theirs = [], []
    for r in read_dyr(andes_cases / "kundur" / "kundur_full.dyr"):
        model = r.model.strip().upper()
        if model == "GENROU":
            q = list(r.params)  # Td10 Td20 Tq10 Tq20 H D xd xq xd1 xq1 xd2 xl S10 S12
            assert float(q[12]) == 0.0  # Kundur's machines are not saturated
            ours.append(f"{r.bus} 'GENSAL' {r.id} {' '.join(q[:2] + q[3:9] + q[10:])} /\n")
            q[9] = q[7]
            theirs.append(f"{r.bus} 'GENROU' {r.id} {' '.join(q)} /\n")
        elif model in ("EXDC2", "TGOV1"):
            line = f"{r.bus} '{r.model.strip()}' {r.id} {' '.join(r.params)} /\n"
            ours.append(line)
            theirs.append(line)
    (tmp_path / "ours.dyr").write_text("".join(ours))
    (tmp_path / "andes.dyr").write_text("".join(theirs))
    return tmp_path / "ours.dyr", tmp_path / "andes.dyr"


def test_unsaturated_gensal_equals_andes_genrou_with_xq_transient_equal_to_xq(andes_cases,
                                                                             tmp_path):
    ours, theirs = kundur_as_gensal(andes_cases, tmp_path)
    r = dyr_run_against_andes(andes_cases, tmp_path / "run", "kundur", ours,
                              {"GENSAL", "EXDC2", "TGOV1"}, 8, 0.3, andes_dyr=theirs)
    assert r["scenario"] is not None and r["omega_max"] > 5e-4 and r["swing_deg"] > 3
    assert r["d_omega"].max() < 1e-5 and r["d_angle"].max() < 0.01


def test_gensal_eigenvalues_equal_andes(andes_cases, tmp_path):
    ours, theirs = kundur_as_gensal(andes_cases, tmp_path)
    raw = andes_cases / "kundur" / "kundur.raw"
    sim = Simulator(dyr_scenario(tmp_path, raw, ours, "kundur_gensal"))
    plant = linearize(sim)
    lam = modal_analysis(plant.a, plant.states, plant.n_machines,
                         plant.machine_buses).eigenvalues
    out = eig_oracle.run_eig_oracle(eig_oracle.files_eig_spec(raw, theirs, sim.case,
                                                              sim.scenario.load_model),
                                    tmp_path / "andes")
    mu = out["mu"]
    tq10 = np.array([float(r.params[2]) for r in read_dyr(theirs) if r.model == "GENROU"])
    extra = np.sort(-1.0 / tq10)
    # ANDES's spectrum = ours and its decoupled e'_d of each machine
    assert len(mu) == len(lam) + len(extra)
    rest = mu
    for e in extra:  # each machine's e'_d taken out once
        k = int(np.argmin(np.abs(rest - e)))
        assert abs(rest[k] - e) < 1e-9
        rest = np.delete(rest, k)
    err = np.abs(paired(lam, rest) - lam) / np.maximum(1.0, np.abs(lam))
    print(f"kundur GENSAL: {len(lam)} eigenvalues against ANDES's GENROU (x'_q = x_q): max "
          f"|d lambda|/max(1, |lambda|) {err.max():.1e}")
    assert err.max() < 1e-6


def test_aec_runs_closed_loop_on_gensal_machines(tmp_path):
    """The AEC on GENSAL units (the small raw case of test_genrou with its DC exciters): its
    E'_q is the machine's transient flux, its nominal x'_q = x_q and T'_q0 = inf (no q-axis
    transient winding), and it acts without losing synchronism."""
    from aec_node.closed_loop import run_closed_loop

    record = gensal_record(1, GENSAL).split(" ", 1)[1]
    sc = load_scenario(write_case(tmp_path, f"1 {record}3 {record}1 'IEEEX1'{DC_EXCITER}"
                                            f"3 'EXDC2'{DC_EXCITER}"))
    sim = Simulator(sc)
    assert np.array_equal(sim.measurements().e_q_prime, sim.x[3 * sim.m:4 * sim.m])
    nominal = sim.machine_params(0)
    assert nominal.x_q_p == nominal.x_q and nominal.T_q0_p == np.inf
    base = run_offline(sc)
    run = run_closed_loop(sc, kinds=["aec", "aec"])
    assert run.diverged is None
    assert np.max(np.abs(run.u)) > 1e-3  # the controllers act
    assert not np.allclose(run.omega / OMEGA_S, base.omega / OMEGA_S, atol=1e-6)
