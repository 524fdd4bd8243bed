"""The measurement model (spm_sim/sensors.py): seeded, reproducible, and what it claims."""

from __future__ import annotations

import numpy as np
import pytest

from aec_node.closed_loop import run_closed_loop
from spm_sim.measurement import MeasurementSet
from spm_sim.paths import config_dir
from spm_sim.scenario import ScenarioError, load_scenario
from spm_sim.sensors import (
    QUANTITIES,
    STANDARD_SIGMA,
    MeasurementModel,
    parse_measurement_config,
    undelivered_input,
)

M = 4
RATINGS = np.array([15.0, 100.0, 300.0, 800.0])


def sample(step: int, offset: float = 0.0) -> MeasurementSet:
    base = np.linspace(0.9, 1.1, M) + offset
    return MeasurementSet(step=step, t=0.01 * step, buses=np.arange(1, M + 1),
                          v_t=base.copy(), delta_rel=0.3 * base, omega=0.01 * base,
                          p_e=0.5 * base, q_e=0.2 * base, e_q_prime=1.1 * base,
                          e_fd=2.0 * base)


def model(**config) -> MeasurementModel:
    return MeasurementModel(parse_measurement_config({"seed": 7, **config}, M), RATINGS)


def values(s: MeasurementSet) -> np.ndarray:
    return np.vstack([getattr(s, q) for q in QUANTITIES])


def test_off_by_default_is_the_identity():
    ideal = MeasurementModel({}, RATINGS)
    meas = sample(3)
    out = ideal.apply(meas)
    assert out.measurements is meas and out.delivered.all()
    assert parse_measurement_config({"enabled": False, "noise": "standard"}) == {}
    assert load_scenario("s2_fault_bus1").measurement == {}


def test_ideal_sensors_stay_ideal_in_a_scenario_copy_and_a_no_effect_config_is_the_identity():
    # a copy re-validates its fields: {} (off) once came back as {"seed": 0}, sensors on with
    # nothing to do, which cost every sample of a launched run the noise path (~100 µs)
    assert parse_measurement_config({}) == {}
    assert load_scenario("s2_fault_bus1").with_horizon(3.0).measurement == {}
    meas = sample(3)
    for config in ({"seed": 5}, {"noise": {"v_t": 0.0}, "quantization": {"omega": 0.0},
                                 "latency_samples": 0, "drop_probability": 0.0}):
        out = model(**config).apply(meas)
        assert out.measurements is meas and out.delivered.all()
    assert model(noise={"v_t": 1e-3}).apply(meas).measurements is not meas


def test_same_seed_same_numbers_other_seed_other_numbers_and_republishing_is_idempotent():
    a, b = model(noise="standard"), model(noise="standard")
    other = MeasurementModel(parse_measurement_config({"seed": 8, "noise": "standard"}, M),
                             RATINGS)
    for k in range(5):
        va, vb = values(a.apply(sample(k)).measurements), values(b.apply(sample(k)).measurements)
        np.testing.assert_array_equal(va, vb)
        np.testing.assert_array_equal(va, values(a.apply(sample(k)).measurements))  # re-sent
        assert not np.array_equal(va, values(other.apply(sample(k)).measurements))


def test_noise_has_the_stated_sigma_power_on_the_machine_rating():
    mm = model(noise="standard")
    draws = np.array([values(mm.apply(sample(k)).measurements) - values(sample(k))
                      for k in range(4000)])
    std, mean = draws.std(axis=0), draws.mean(axis=0)
    for i, q in enumerate(QUANTITIES):
        sigma = STANDARD_SIGMA[q] * (RATINGS / 100.0 if q in ("p_e", "q_e") else np.ones(M))
        np.testing.assert_allclose(std[i], sigma, rtol=0.06, atol=1e-15)
        assert np.all(np.abs(mean[i]) <= 5.0 * sigma / np.sqrt(len(draws))), q  # unbiased


def test_latency_delays_the_same_noisy_samples_and_repeats_the_first():
    prompt, late = model(noise="standard"), model(noise="standard", latency_samples=3)
    early = [values(prompt.apply(sample(k, 0.01 * k)).measurements) for k in range(10)]
    delayed = [values(late.apply(sample(k, 0.01 * k)).measurements) for k in range(10)]
    for k in range(10):
        np.testing.assert_array_equal(delayed[k], early[max(0, k - 3)])


def test_per_machine_overrides_and_quantization():
    mm = model(noise={"v_t": 0.001}, quantization={"v_t": 0.01, "p_e": 0.05},
               machines={"machine_02": {"noise": {"v_t": 0.1}, "latency_samples": 1}, 4: {
                   "quantization": {"v_t": 0.0}}})
    assert mm.sigma[QUANTITIES.index("v_t")].tolist() == [0.001, 0.1, 0.001, 0.001]
    assert mm.latency.tolist() == [0, 1, 0, 0]
    out = mm.apply(sample(0)).measurements
    q = out.v_t[[0, 1, 2]] / 0.01
    np.testing.assert_allclose(q, np.round(q), atol=1e-9)
    p_step = 0.05 * RATINGS / 100.0  # on the machine's rating
    np.testing.assert_allclose(out.p_e / p_step, np.round(out.p_e / p_step), atol=1e-9)


def test_drops_have_the_stated_probability_and_never_hit_step_0():
    mm = model(drop_probability=0.2)
    delivered = np.array([mm.apply(sample(k)).delivered for k in range(3000)])
    assert delivered[0].all()
    assert abs(1.0 - delivered[1:].mean() - 0.2) < 0.02
    again = model(drop_probability=0.2)
    np.testing.assert_array_equal(delivered[:50],
                                  [again.apply(sample(k)).delivered for k in range(50)])
    assert undelivered_input(0.03, "hold") == 0.03 and undelivered_input(0.03, "zero") == 0.0


@pytest.mark.parametrize("config,needle", [
    ({"noise": {"v_tt": 0.1}}, "noise.v_tt"),
    ({"noise": {"v_t": -0.1}}, "noise.v_t"),
    ({"drop_probability": 1.0}, "drop_probability"),
    ({"latency_samples": 1.5}, "latency_samples"),
    ({"machines": {"machine_99": {}}}, "machines.machine_99"),
    ({"jitter": 1}, "jitter"),
    ({"noise": "pmu"}, "noise"),
])
def test_bad_configuration_is_a_clear_scenario_error(tmp_path, config, needle):
    import yaml

    doc = yaml.safe_load((config_dir() / "scenarios" / "s1_line_outage.yaml").read_text())
    doc["measurement"] = config
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ScenarioError, match="measurement") as info:
        load_scenario(path)
    assert needle in str(info.value) and str(path) in str(info.value)


def short_s2(measurement: dict):
    sc = load_scenario("s2_fault_bus1")
    return sc.with_(t_end=0.5, events=[e for e in sc.events if e.t <= 0.5],
                    measurement=measurement)


def test_in_process_loop_with_noise_latency_and_drops_is_reproducible(tmp_path):
    """Self-consistency: the same seed gives the same run to the last bit; another seed does
    not; the ideal sensors give the run without a measurement model."""
    params = tmp_path / "ekf.yaml"
    params.write_text("/**:\n  ros__parameters:\n    estimator:\n      kind: ekf\n")
    noisy = {"seed": 11, "noise": "standard", "latency_samples": 1, "drop_probability": 0.05}
    first = run_closed_loop(short_s2(noisy), params)
    second = run_closed_loop(short_s2(noisy), params)
    third = run_closed_loop(short_s2({**noisy, "seed": 12}), params)
    for name in ("u", "omega", "e_fd", "q_e", "e_q_prime"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name), err_msg=name)
    assert np.abs(first.u).max() > 1e-4
    assert not np.array_equal(first.u, third.u)
    ideal = run_closed_loop(short_s2({}), params)
    assert not np.array_equal(first.u, ideal.u)
