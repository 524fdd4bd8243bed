"""AEC options beyond the paper's law (aec_node/aec.py, settings.aec): output gain,
anti-windup (frozen adaptation while the output is limited), re-anchoring of the equilibrium.
Oracles: eq. (17) with the paper's settings (the options off), a first-order lag by hand.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
import yaml
from test_controllers import DT, PARAMS, measurement

from aec_node.controllers import make_controller
from aec_node.settings import AecSettings, load_parameters_file, settings_from_dict

ROOT = Path(__file__).resolve().parents[1]
PAPER = {"initial_estimates": "zero", "c1": 1.0, "mu1": 0.1, "mu2": 0.1, "gains": [1.0] * 5}


def started(aec: dict):
    ctrl = make_controller("aec", PARAMS, {"aec": {**PAPER, **aec}}, DT)
    ctrl.capture_equilibrium(measurement(0))
    return ctrl


def test_defaults_are_the_paper_law():
    a = settings_from_dict({}).aec
    assert (a.output_gain, a.anti_windup, a.reanchor_s, a.leakage) == (1.0, "off", 0.0, 0.0)
    assert (a.initial_estimates, a.c1, a.gains) == ("zero", 1.0, (1.0,) * 5)


def test_output_gain_scales_u_before_the_limit():
    m = measurement(1, e_q=1.15, e_q_prime=1.15, omega=0.3)
    ref = started({"u_max": 0.0})
    u_ref, _ = ref.update(m)
    scaled = started({"u_max": 0.0, "output_gain": 0.05})
    u, _ = scaled.update(m)
    assert u == pytest.approx(0.05 * u_ref, rel=1e-12)
    # the estimates do not see the output gain: the law itself is unchanged
    assert scaled.diagnostics()["estimates"] == pytest.approx(ref.diagnostics()["estimates"])
    limited = started({"u_max": 0.001, "output_gain": 0.05})
    assert limited.update(m)[0] == pytest.approx(math.copysign(0.001, u_ref))


@pytest.mark.parametrize("anti_windup", ["off", "freeze"])
def test_anti_windup_freezes_adaptation_only_while_limited(anti_windup):
    big = measurement(1, e_q=1.30, e_q_prime=1.30, omega=0.5)  # |u| = O(0.2) > u_max
    ctrl = started({"u_max": 0.01, "anti_windup": anti_windup})
    before = list(ctrl.diagnostics()["estimates"])
    ctrl.update(big)
    after = ctrl.diagnostics()["estimates"]
    assert ctrl.diagnostics()["saturated"]
    if anti_windup == "freeze":
        assert after == before
    else:
        assert after != before
    # inside the limit both adapt the same way
    free = started({"u_max": 0.0, "anti_windup": anti_windup})
    small = measurement(1, e_q=1.101, e_q_prime=1.101)
    free.update(small)
    assert free.diagnostics()["estimates"] != before


def test_reanchor_is_a_first_order_lag_of_the_equilibrium():
    tau, dev, n = 0.5, 0.04, 30
    ctrl = started({"reanchor_s": tau, "gains": [0.0] * 5, "u_max": 0.0})
    e_q = 1.10 + dev
    for k in range(1, n + 1):
        ctrl.update(measurement(k, e_q=e_q, e_q_prime=e_q))
    # sample k uses the anchor of k-1 updates: Ẽ_q = dev (1 - a)^(k-1), a = 1 - e^{-dt/τ}
    expected = dev * math.exp(-DT / tau) ** (n - 1)
    assert ctrl.diagnostics()["e_q_tilde"] == pytest.approx(expected, rel=1e-9)
    assert ctrl.anchor[2] == pytest.approx(e_q - dev * math.exp(-DT / tau) ** n, rel=1e-12)


def test_without_reanchor_the_equilibrium_stays():
    ctrl = started({})
    anchor = ctrl.anchor  # a tuple: replaced, never changed in place
    for k in range(1, 50):
        ctrl.update(measurement(k, e_q=1.2, e_q_prime=1.2))
    assert list(ctrl.anchor) == list(anchor)
    assert ctrl.diagnostics()["e_q_tilde"] == pytest.approx(0.1)


@pytest.mark.parametrize("key,value,match", [("output_gain", 0.0, "output_gain"),
                                             ("anti_windup", "clip", "anti_windup"),
                                             ("reanchor_s", -1.0, "reanchor_s")])
def test_bad_option_values_are_clear_errors(key, value, match):
    with pytest.raises(ValueError, match=match):
        settings_from_dict({"aec": {key: value}})


def _script_module(name: str):
    import importlib.util
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_parameter_files_hold_the_paper_law_and_the_recommended_setting():
    """controllers_paper.yaml = the code defaults (the paper); controllers_avr_summing.yaml =
    the setting scripts/tune_aec.py measured on S2, with the output gain 1/K_A of the AC4C at
    the summing junction; controllers.yaml (the controller as the excitation system, the
    default) = that setting with scripts/tune_limits.py's chosen candidate on the n-1 set
    (its limit group and c1)."""
    paper = load_parameters_file(ROOT / "config" / "controllers_paper.yaml")
    assert paper.aec == AecSettings()
    shipped = yaml.safe_load((ROOT / "config" / "controllers.yaml").read_text())
    shipped = shipped["/**"]["ros__parameters"]
    a = settings_from_dict(shipped).aec
    b = load_parameters_file(ROOT / "config" / "controllers_avr_summing.yaml").aec
    tune = _script_module("tune_aec")
    limits = _script_module("tune_limits")
    assert (a.output_gain, b.output_gain) == (1.0, tune.RECOMMENDED_OUTPUT_GAIN["b"])
    assert b.output_gain == pytest.approx(1 / 200)
    on_s2 = settings_from_dict({"aec": tune.RECOMMENDED}).aec
    assert replace(b, output_gain=1.0) == on_s2
    chosen = limits.CANDIDATES[limits.SHIPPED][1]
    assert replace(a, c1=on_s2.c1) == on_s2 and a.c1 == chosen["aec"]["c1"]
    assert shipped["limit"] == chosen["limit"]
    for layout, name in (("a", "controllers.yaml"), ("b", "controllers_avr_summing.yaml")):
        rnc = load_parameters_file(ROOT / "config" / name).rnc
        assert rnc == settings_from_dict({"rnc": tune.RNC_RECOMMENDED[layout]}).rnc, layout
