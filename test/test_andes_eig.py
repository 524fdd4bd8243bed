"""The small-signal analysis against ANDES 2.0's EIG routine (independent oracle, own venv).

Same system in both tools, built from the product's own data (scripts/andes_env.py writes the
oracle's input; scripts/andes_eig_oracle.py runs ANDES's PFlow, TDS initialization and EIG in
the ANDES venv): MATPOWER case118 (ANDES's line regularization compensated), constant-
impedance loads, the product's machine data on the system base.

Cases (CASES):
- "classical": every unit GENCLS (E' behind x'_d, M = 2H, D) against the product's
  classical model. Required: the 10 least-damped electromechanical modes agree to
  1e-3 Hz and 1e-3 in damping ratio; here every one of the 108 eigenvalues is compared.
- "two-axis": GENROU with its sub-transient time constants set to 0 (T''_d0 = T''_q0 = 0),
  which ANDES's EIG folds into the algebraic part (states of zero time constant, andes/
  routines/eig.py); GENROU's zero-sub-transient limit is the two-axis model (P. W. Sauer,
  M. A. Pai, "Power System Dynamics and Stability", 1998, Sec. 6.4-6.5; the sub-transient
  fluxes then follow E'_q, E'_d algebraically), saturation off; constant E_fd.
- "two-axis-exciters": the same GENROU with the closest ANDES exciters to ours, IEEEX1
  (IEEE DC1A) on the DC1C units and EXAC4 (PSS/E EXAC4) on the AC4C units, the product's
  parameters (K_E as computed at initialization), T_R = 0 passed through (ANDES folds it).
  What differs is nonlinear only, inactive at this equilibrium (no limit is reached,
  test_small_signal.py): IEEEX1 scales its V_R limits with V_T (DC1C: constant), EXAC4 clips
  its output (AC4C: non-windup state limit) and takes V_IMAX/V_IMIN outside its typical
  range (warning only), EXAC4 has no supplementary-signal input (none is used here).
  Measured here: the two linear models are the same, so the comparison uses the same
  tolerances as the classical case.
Every eigenvalue is paired one-to-one with ANDES's (linear_sum_assignment on |λ - μ|);
measured max |Δλ|/max(1, |λ|): 2.6e-12 (classical), 7e-12 (two-axis), 2e-8 (exciters, the
fastest exciter eigenvalues; 1e-10 on the electromechanical modes).
A 1 % change of one machine's inertia moves the least-damped modes by more than 1e-3 Hz: the
tolerances are far from noise (test_tolerances_are_meaningful).

Under CI (CI=true) an oracle that cannot run is a failure; elsewhere the tests skip with
the reason. ANDES's first run generates code into ~/.andes (~25 s, once).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load_script
from scipy.optimize import linear_sum_assignment

from spm_sim.scenario import load_scenario
from spm_sim.simulator import Simulator
from spm_sim.small_signal import linearize, modal_analysis

FREQ_TOL_HZ = 1e-3
ZETA_TOL = 1e-3
EIG_REL_TOL = 1e-6  # every eigenvalue, |Δλ| / max(1, |λ|)
N_MODES = 10


andes_env = load_script("andes_env")
eig_oracle = load_script("andes_eig_oracle")

CASES = {
    "classical": ("classical", "none"),
    "two-axis": ("two_axis", "none"),
    "two-axis-exciters": ("two_axis", "avr_summing"),
}


@pytest.fixture(scope="module", params=list(CASES), ids=list(CASES))
def both(request, andes_ready, tmp_path_factory) -> dict:
    machine_model, exciter_input = CASES[request.param]
    sc = load_scenario("s2_fault_bus1").with_(machine_model=machine_model,
                                              exciter_input=exciter_input, events=[])
    sim = Simulator(sc)
    plant = linearize(sim)
    ours = modal_analysis(plant.a, plant.states, plant.n_machines, plant.machine_buses)
    out = eig_oracle.run_eig_oracle(eig_oracle.eig_spec(sim, request.param),
                                    tmp_path_factory.mktemp("andes_eig"))
    return {"case": request.param, "sim": sim, "plant": plant, "ours": ours, "andes": out}


def paired(ours: np.ndarray, theirs: np.ndarray) -> np.ndarray:
    """theirs reordered so that theirs[i] is paired with ours[i] (one-to-one, nearest; NaN
    where theirs has fewer)."""
    cost = np.abs(ours[:, None] - theirs[None, :])
    rows, cols = linear_sum_assignment(cost)
    out = np.full(len(ours), np.nan + 0j)
    out[rows] = theirs[cols]
    return out


def mode_differences(modes, mu: np.ndarray) -> tuple[np.ndarray, ...]:
    """ANDES's frequency and damping ratio of the eigenvalue paired with each of our modes,
    and |Δf|, |Δζ| (Hz, -)."""
    match = paired(np.array([md.eigenvalue for md in modes]), mu[mu.imag > 0])
    f_andes = match.imag / (2 * np.pi)
    zeta_andes = -match.real / np.abs(match)
    df = np.abs(f_andes - [md.freq_hz for md in modes])
    dz = np.abs(zeta_andes - [md.damping_ratio for md in modes])
    return f_andes, zeta_andes, df, dz


def test_andes_initializes_at_the_same_equilibrium(both):
    assert float(both["andes"]["init_residual"]) < 1e-9
    assert both["plant"].max_f < 1e-9


def test_every_eigenvalue_matches_andes(both):
    lam = both["ours"].eigenvalues
    mu = both["andes"]["mu"]
    assert len(mu) == len(lam), "ANDES and the product reduce to different state counts"
    err = np.abs(paired(lam, mu) - lam) / np.maximum(1.0, np.abs(lam))
    print(f"{both['case']}: {len(lam)} eigenvalues, max rel. difference {err.max():.1e}")
    assert err.max() < EIG_REL_TOL


def test_least_damped_electromechanical_modes_match_andes(both):
    modes = both["ours"].oscillatory(electromechanical_only=True)[:N_MODES]
    assert len(modes) == N_MODES
    f_andes, zeta_andes, df, dz = mode_differences(modes, both["andes"]["mu"])
    for md, fa, za in zip(modes, f_andes, zeta_andes, strict=True):
        print(f"  {md.freq_hz:.5f} Hz ζ {md.damping_ratio:.5f} | ANDES {fa:.5f} Hz ζ {za:.5f}")
    print(f"{both['case']}: max |Δf| {df.max():.1e} Hz, max |Δζ| {dz.max():.1e}")
    assert df.max() < FREQ_TOL_HZ and dz.max() < ZETA_TOL, (df.max(), dz.max())


def test_participation_of_machines_matches_andes(both):
    """Machine participation of the least-damped modes from ANDES's own eigenvectors
    (|w_ik| |v_ki| normalized per mode; ANDES's returned pfactors are not normalized per mode,
    see scripts/andes_eig_oracle.py)."""
    names = [str(n) for n in both["andes"]["x_name"]]
    machine_of = np.array([_andes_machine(n, both) for n in names])
    p = np.abs(both["andes"]["left"]) * np.abs(both["andes"]["right"])  # states x modes
    p /= p.sum(axis=0)
    mu = both["andes"]["mu"]
    m = both["plant"].n_machines
    worst = 0.0
    for md in both["ours"].oscillatory(electromechanical_only=True)[:N_MODES]:
        k = int(np.argmin(np.abs(mu - md.eigenvalue)))
        sel = machine_of >= 0
        theirs = np.bincount(machine_of[sel], weights=p[sel, k], minlength=m)
        worst = max(worst, float(np.max(np.abs(theirs - md.machine_participation))))
    print(f"{both['case']}: max |Δ machine participation| {worst:.1e}")
    assert worst < 1e-6


def _andes_machine(name: str, both: dict) -> int:
    """0-based machine of an ANDES state name ('delta GENCLS G3', 'vp IEEEX1 X7', ...)."""
    dev = name.split()[-1]
    if dev.startswith("G"):
        return int(dev[1:])
    if dev.startswith("X"):  # exciters are added in the spec's order
        return _exciter_machines(both)[int(dev[1:])]
    return -1


def _exciter_machines(both: dict) -> list[int]:
    dyn = both["sim"].dyn
    return [j for j, kind in enumerate(dyn.exciter) if kind in ("DC1C", "AC4C")]


def test_tolerances_are_meaningful():
    """A 1 % change of one machine's inertia (the top participant of the least-damped
    classical mode) moves the least-damped modes by more than the tolerance."""
    sim = Simulator(load_scenario("s2_fault_bus1").with_(machine_model="classical",
                                                         exciter_input="none", events=[]))
    plant = linearize(sim)
    ours = modal_analysis(plant.a, plant.states, plant.n_machines)
    modes = ours.oscillatory(electromechanical_only=True)[:N_MODES]
    j = modes[0].top_participants[0]["machine"] - 1
    a = plant.a.copy()
    a[plant.states.names.index(f"omega[{j + 1}]")] /= 1.01  # dω/dt ∝ 1/H: the whole row
    other = modal_analysis(a, plant.states, plant.n_machines)
    lam = np.array([md.eigenvalue for md in modes])
    moved = paired(lam, np.array([md.eigenvalue for md in other.oscillatory(True)]))
    assert np.max(np.abs(moved.imag - lam.imag)) / (2 * np.pi) > FREQ_TOL_HZ
