"""The screen's critical clearing time against the equal-area criterion (an analytic oracle).

System: a classical machine (constant E' behind X'_d) on an infinite bus, Kundur's Example
12.1 data (P. Kundur, "Power System Stability and Control", 1994, Sec. 12.3: X'_d = 0.3,
H = 3.5 s, X_E = 0.65 on 2220 MVA, P = 0.9, Q = 0.3 at E_t = 1), no losses, D = 0. A bolted
three-phase fault at the machine's terminal makes P_e = 0; cleared
without a trip, the post-fault system is the pre-fault one. Equal areas (Kundur Sec. 13.1.3,
eq. 13.15 with δ_max = π − δ_0):
    cos δ_c = (P_m / P_max)(π − 2 δ_0) − cos δ_0,   P_max = E' E_B / (X'_d + X_E),
and with P_e = 0 the rotor accelerates as δ(t) = δ_0 + ω_s P_m t² / (4 H), so
    t_c = sqrt(4 H (δ_c − δ_0) / (ω_s P_m)).
The screen's bisection (spm_analysis.screen_task) must bracket t_c: its CCT stable, its cct_hi
unstable, t_c between them (trapezoidal rule, h = 5 ms: the fault-on motion, ω linear in t,
it integrates exactly; the post-fault swing's error moves the CCT far less than 1 ms).

The infinite bus is a machine with H = 1e9 s and reactances of 1e-7 pu at the slack bus, as in
test_small_signal_smib.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from spm_analysis.screen_task import ScreenOptions, ScreenTask, critical_clearing_time
from spm_sim.contingencies import Contingency
from spm_sim.scenario import validate_scenario
from spm_sim.units import OMEGA_S

S_MACHINE, S_SYSTEM = 2220.0, 100.0
P, Q, ET = 0.9, 0.3, 1.0  # machine base
X_E, XD_P, H = 0.65, 0.3, 3.5
X_INF, H_INF = 1e-7, 1e9
# The fault's reactance, system base: the events' default 1e-4 pu leaves P_e at 1.1 % of P_m
# during the fault here (the infinite bus still feeds the machine's terminal through it), which
# moves the CCT by 1 ms; 1e-7 pu leaves 1e-5 %.
X_FAULT = 1e-7


def equal_area_cct() -> float:
    i_t = complex(P, -Q) / ET
    e_p = ET + 1j * XD_P * i_t  # E' (E_t on the real axis)
    e_b = ET - 1j * X_E * i_t
    delta0 = float(np.angle(e_p) - np.angle(e_b))
    p_max = abs(e_p) * abs(e_b) / (XD_P + X_E)
    delta_c = math.acos(P / p_max * (math.pi - 2 * delta0) - math.cos(delta0))
    return math.sqrt(4 * H * (delta_c - delta0) / (OMEGA_S * P))


def smib_scenario(tmp_path):
    i_t = complex(P, -Q) / ET
    e_b = float(abs(ET - 1j * X_E * i_t))
    case = tmp_path / "smib"
    case.mkdir()
    (case / "case.yaml").write_text(yaml.safe_dump({"name": "smib", "base_mva": S_SYSTEM}))
    (case / "bus.csv").write_text(
        "BUS_I,BUS_TYPE,PD,QD,GS,BS,BUS_AREA,VM,VA,BASE_KV,ZONE,VMAX,VMIN\n"
        f"1,2,0,0,0,0,1,{ET},0,24,1,1.1,0.9\n2,3,0,0,0,0,1,{e_b!r},0,24,1,1.1,0.9\n")
    (case / "gen.csv").write_text(
        "GEN_BUS,PG,QG,QMAX,QMIN,VG,MBASE,GEN_STATUS,PMAX,PMIN\n"
        f"1,{P * S_MACHINE!r},0,9999,-9999,{ET},{S_MACHINE},1,9999,0\n"
        f"2,0,0,9999,-9999,{e_b!r},{S_SYSTEM},1,9999,-9999\n")
    (case / "branch.csv").write_text(
        "F_BUS,T_BUS,BR_R,BR_X,BR_B,RATE_A,RATE_B,RATE_C,TAP,SHIFT,BR_STATUS,ANGMIN,ANGMAX\n"
        f"1,2,0,{X_E * S_SYSTEM / S_MACHINE!r},0,0,0,0,0,0,1,-360,360\n")
    units = [{"gen": 0, "bus": 1, "mva": S_MACHINE, "xd": 1.81, "xq": 1.76, "xd_p": XD_P,
              "xq_p": 0.5, "Td0_p": 8.0, "Tq0_p": 0.4, "H": H, "D": 0.0, "exciter": "none"},
             {"gen": 1, "bus": 2, "mva": S_SYSTEM, "xd": 1.000001 * X_INF, "xq": X_INF,
              "xd_p": X_INF, "xq_p": X_INF, "Td0_p": 10.0, "Tq0_p": 10.0, "H": H_INF,
              "D": 0.0, "exciter": "none"}]
    (tmp_path / "dyn.yaml").write_text(yaml.safe_dump({"units": units}))
    return validate_scenario({
        "name": "smib", "case": str(case), "dynamics": str(tmp_path / "dyn.yaml"),
        "machine_model": "classical", "exciter_input": "none", "h": 0.005,
        "dt_control": 0.005, "t_end": 3.0, "controllers": {"default": "none"}},
        tmp_path / "scenario.yaml")


def test_the_bisected_cct_brackets_the_equal_area_cct(tmp_path):
    t_c = equal_area_cct()
    assert 0.1 < t_c < 0.5  # a clearing time the bracket below holds
    fault = Contingency(id="terminal_fault", kind="file",
                        start=({"kind": "bus_fault", "bus": 1, "x": X_FAULT},),
                        clear=({"kind": "fault_clear", "bus": 1},))
    options = ScreenOptions(t_start=0.1, t_clear=0.05, t_end=3.0, cct_t_end=3.0,
                            cct_bracket=(0.0, 0.6), cct_tol=0.001)
    task = ScreenTask(smib_scenario(tmp_path), fault, "none", {}, options)
    search = critical_clearing_time(task, {})
    assert search.censored == ""
    assert search.cct_hi - search.cct == pytest.approx(options.cct_tol)
    assert search.cct <= t_c <= search.cct_hi, (search, t_c)
    assert search.critical_machine == "machine_01"
    print(f"equal-area CCT {t_c * 1e3:.2f} ms, bisection [{search.cct * 1e3:.0f}, "
          f"{search.cct_hi * 1e3:.0f}] ms in {search.runs} runs")
