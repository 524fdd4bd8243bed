"""Measurement model between the plant and the controllers: noise, quantization, latency, drops.

The simulator's MeasurementSet is the plant's true state at sample k. A MeasurementModel turns it
into what each machine's sensors publish at sample k, per quantity and per machine:

    published_j(k) = quantize(true_j(k - N_j) + σ_j ⊙ n_j(k - N_j)),   n ~ N(0, I), seeded
    delivered_j(k) = (k == 0) or (r_j(k) >= p_j),                        r ~ U(0, 1), seeded

with N_j the latency in samples (the first samples repeat sample 0, the pre-disturbance
equilibrium), p_j the drop probability. The noise of a sample belongs to the instant it was
measured (a later delivery carries the same noisy value), the drop to the delivery. Both come
from counter-based streams: numpy's SeedSequence([seed, stream, step]), so the published
sample k is a pure function of (seed, the true samples up to k): re-publishing a step (the
lockstep handshake re-sends step 0) gives the same numbers, and the in-process loop and the
ROS simulator node, which both call :meth:`MeasurementModel.apply` once per sample, publish
bit-identical values. V_t is a magnitude: it is clipped at 0 after the noise.

Dropped samples: a machine whose sample is not delivered gets no measurement, so its
controller cannot answer; its input follows the run's missing-command policy at once
(:func:`undelivered_input`: "hold" the input applied so far, or "zero"), in the ROS node as in
the in-process loop. Step 0 is never dropped (the lockstep handshake and the equilibrium
capture need it).

Scenario YAML (`measurement:`; absent, empty or `enabled: false` = the ideal sensors of the
paper, the plant's values unchanged, as is a configuration with nothing to do):

    measurement:
      seed: 1                  # int >= 0
      noise: standard          # or {quantity: σ}; quantities not named have no noise
      quantization: {v_t: 1.0e-4}   # rounding step per quantity (0 = none)
      latency_samples: 0       # int >= 0
      drop_probability: 0.0    # 0 <= p < 1
      machines:                # per-machine overrides (1-based index or machine_NN)
        machine_07: {noise: {v_t: 0.01}, latency_samples: 2, drop_probability: 0.05}

Units of σ and of the quantization step: as the measurement (spm_sim.measurement) on the system
base, except p_e and q_e, which are per unit of the machine's own rating (instrument accuracy
is a fraction of the rated range). `noise: standard` is STANDARD_SIGMA; why each value:
docs/estimators.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from spm_sim.dynamics import case_machine_data
from spm_sim.interface import MachineId
from spm_sim.measurement import LocalMeasurement, MeasurementSet
from spm_sim.units import S_BASE_MVA

QUANTITIES = LocalMeasurement.QUANTITIES
ON_MACHINE_BASE = ("p_e", "q_e")  # σ and quantization step per unit of the machine's rating
MISSING_POLICIES = ("hold", "zero")

# IEC/IEEE 60255-118-1:2018 (= IEEE C37.118.1-2011 steady-state limits): TVE <= 1 %, i.e. a
# magnitude error of 1 % or a phase error of 0.01 rad each use the whole budget; FE <= 0.005 Hz.
# Each limit is taken as 3σ of a Gaussian error (docs/estimators.md).
TVE_LIMIT = 0.01
FE_LIMIT_HZ = 0.005
STANDARD_SIGMA: dict[str, float] = {
    "v_t": TVE_LIMIT / 3.0,  # pu
    # δ̃ = δ - θ: the PMU's phase error and a rotor-angle transducer of the same accuracy
    "delta_rel": math.sqrt(2.0) * TVE_LIMIT / 3.0,  # rad
    # speed: a frequency measurement within the FE limit (rad/s = 2π Hz)
    "omega": 2.0 * math.pi * FE_LIMIT_HZ / 3.0,  # rad/s
    # S = V I*: the V and I phasor errors add (per component, at rated current)
    "p_e": math.sqrt(2.0) * TVE_LIMIT / 3.0,  # pu of the machine rating
    "q_e": math.sqrt(2.0) * TVE_LIMIT / 3.0,
    "e_q_prime": 0.0,  # not a measurement: the plant's own value (the ideal estimator)
    # field voltage through a DC transducer, accuracy class 0.5 (IEC 60688) over 3 pu: 3σ
    "e_fd": 0.005 * 3.0 / 3.0,  # pu: ±0.015 pu = 3σ
}
SPEC_KEYS = ("noise", "quantization", "latency_samples", "drop_probability")
TOP_KEYS = ("enabled", "seed", *SPEC_KEYS, "machines")
_NOISE_STREAM, _DROP_STREAM = 0, 1


class MeasurementConfigError(ValueError):
    """A malformed `measurement:` mapping; the message names the key."""


def _number(key: str, value: object, low: float = 0.0, high: float = math.inf,
            high_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MeasurementConfigError(f"'{key}': expected a number, got {value!r}")
    if value < low or value > high or (high_open and value >= high):
        bound = f"[{low:g}, {high:g}{')' if high_open else ']'}"
        raise MeasurementConfigError(f"'{key}': expected a number in {bound}, got {value!r}")
    return float(value)


def _per_quantity(key: str, value: object, allow_standard: bool) -> dict[str, float]:
    if allow_standard and value == "standard":
        return dict(STANDARD_SIGMA)
    if not isinstance(value, Mapping):
        what = "'standard' or " if allow_standard else ""
        raise MeasurementConfigError(f"'{key}': expected {what}a mapping {{quantity: value}}, "
                                     f"got {value!r}")
    out = {}
    for name, v in value.items():
        if name not in QUANTITIES:
            raise MeasurementConfigError(f"'{key}.{name}': unknown quantity; known "
                                         f"{list(QUANTITIES)}")
        out[str(name)] = _number(f"{key}.{name}", v)
    return out


def _spec(prefix: str, doc: Mapping) -> dict:
    out: dict = {}
    if "noise" in doc:
        out["noise"] = _per_quantity(f"{prefix}noise", doc["noise"], allow_standard=True)
    if "quantization" in doc:
        out["quantization"] = _per_quantity(f"{prefix}quantization", doc["quantization"],
                                            allow_standard=False)
    if "latency_samples" in doc:
        n = doc["latency_samples"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise MeasurementConfigError(f"'{prefix}latency_samples': expected an integer >= 0, "
                                         f"got {n!r}")
        out["latency_samples"] = int(n)
    if "drop_probability" in doc:
        out["drop_probability"] = _number(f"{prefix}drop_probability", doc["drop_probability"],
                                          0.0, 1.0, high_open=True)
    return out


def machine_index(key: object, n_machines: int | None) -> MachineId:
    """The machine of a key 7 or "machine_07" (1-based)."""
    try:
        machine = MachineId.parse(key)
        return machine.check(n_machines) if n_machines is not None else machine
    except (ValueError, TypeError, AttributeError):
        upper = f"..{n_machines}" if n_machines else ""
        raise MeasurementConfigError(f"'machines.{key}': expected a machine index 1{upper} "
                                     "or machine_NN") from None


def parse_measurement_config(doc: object, n_machines: int | None = None) -> dict:
    """Validate a scenario's `measurement:` mapping; the normalized form ({} = off).

    The normalized form is itself a valid input (Scenario.with_ re-validates it).
    """
    if doc is None or doc == {}:  # absent or empty: the ideal sensors (and {} stays {}
        return {}                  # when a scenario's copy re-validates it)
    if not isinstance(doc, Mapping):
        raise MeasurementConfigError(f"expected a mapping, got {type(doc).__name__}")
    unknown = sorted(set(map(str, doc)) - set(TOP_KEYS))
    if unknown:
        raise MeasurementConfigError(f"'{unknown[0]}': unknown key; allowed {list(TOP_KEYS)}")
    enabled = doc.get("enabled", True)
    if not isinstance(enabled, bool):
        raise MeasurementConfigError(f"'enabled': expected true or false, got {enabled!r}")
    if not enabled:
        return {}
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise MeasurementConfigError(f"'seed': expected an integer >= 0, got {seed!r}")
    out = {"seed": int(seed), **_spec("", doc)}
    machines = doc.get("machines", {}) or {}
    if not isinstance(machines, Mapping):
        raise MeasurementConfigError("'machines': expected a mapping {machine_NN: {...}}")
    per_machine = {}
    for key, spec in machines.items():
        j = machine_index(key, n_machines)
        if not isinstance(spec, Mapping):
            raise MeasurementConfigError(f"'machines.{key}': expected a mapping")
        extra = sorted(set(map(str, spec)) - set(SPEC_KEYS))
        if extra:
            raise MeasurementConfigError(f"'machines.{key}.{extra[0]}': unknown key; allowed "
                                         f"{list(SPEC_KEYS)}")
        per_machine[j] = _spec(f"machines.{key}.", spec)
    if per_machine:
        out["machines"] = per_machine
    return out


def undelivered_input(u_applied: float, policy: str) -> float:
    """The input of a machine whose controller got no sample: the missing-command policy."""
    if policy == "hold":
        return u_applied
    if policy == "zero":
        return 0.0
    raise ValueError(f"missing-command policy must be one of {MISSING_POLICIES}, got {policy!r}")


@dataclass(frozen=True)
class SensedSample:
    """What the sensors publish at one sample: values per machine and who gets one."""

    measurements: MeasurementSet
    delivered: np.ndarray  # bool per machine


class MeasurementModel:
    """Per-machine sensors (see the module docstring). Off (identity) for an empty config."""

    def __init__(self, config: Mapping, ratings_mva: np.ndarray,
                 base_mva: float = S_BASE_MVA) -> None:
        ratings = np.asarray(ratings_mva, dtype=float)
        m = len(ratings)
        self.m = m
        self.seed = int(config.get("seed", 0))
        self.sigma = np.zeros((len(QUANTITIES), m))
        self.quantum = np.zeros((len(QUANTITIES), m))
        self.latency = np.zeros(m, dtype=int)
        self.drop_probability = np.zeros(m)
        overrides = config.get("machines", {})
        for j in range(m):
            spec = {**{k: config[k] for k in SPEC_KEYS if k in config}}
            own = overrides.get(MachineId.from_position(j), {})
            for key in ("noise", "quantization"):
                if key in own:
                    spec[key] = {**spec.get(key, {}), **own[key]}
            for key in ("latency_samples", "drop_probability"):
                if key in own:
                    spec[key] = own[key]
            scale = {q: ratings[j] / base_mva if q in ON_MACHINE_BASE else 1.0
                     for q in QUANTITIES}
            for i, q in enumerate(QUANTITIES):
                self.sigma[i, j] = spec.get("noise", {}).get(q, 0.0) * scale[q]
                self.quantum[i, j] = spec.get("quantization", {}).get(q, 0.0) * scale[q]
            self.latency[j] = spec.get("latency_samples", 0)
            self.drop_probability[j] = spec.get("drop_probability", 0.0)
        # a configuration that changes nothing (a seed alone, zero noise) is the identity
        # too: the sample path costs ~100 µs per sample of 54 machines, the identity ~1
        self.enabled = bool(self.sigma.any() or self.quantum.any() or self.latency.any()
                            or self.drop_probability.any())
        self._v_t_row = QUANTITIES.index("v_t")
        self._history: dict[int, np.ndarray] = {}  # measured step -> published values (q, m)
        self._all = np.ones(m, dtype=bool)

    @classmethod
    def from_scenario(cls, scenario) -> MeasurementModel:
        """The scenario's sensors, with the machine ratings of its dynamics data."""
        config = getattr(scenario, "measurement", {}) or {}
        return cls(config, case_machine_data(scenario.case, scenario.dynamics).mva)

    # --- one sample ------------------------------------------------------------------------
    def apply(self, meas: MeasurementSet) -> SensedSample:
        """The published sample for meas.step (call once per sample, in step order)."""
        if not self.enabled:
            return SensedSample(meas, self._all)
        if len(meas) != self.m:
            raise ValueError(f"measurement model for {self.m} machines got {len(meas)}")
        k = int(meas.step)
        self._history[k] = self._measured(meas)
        oldest = k - int(self.latency.max())
        for step in [s for s in self._history if s < oldest]:
            del self._history[step]
        source = np.maximum(k - self.latency, 0)
        values = np.empty((len(QUANTITIES), self.m))
        for s in np.unique(source):
            cols = source == s
            values[:, cols] = self._stored(int(s))[:, cols]
        published = MeasurementSet(step=meas.step, t=meas.t, buses=meas.buses,
                                   **{q: values[i] for i, q in enumerate(QUANTITIES)})
        return SensedSample(published, self._delivered(k))

    def _measured(self, meas: MeasurementSet) -> np.ndarray:
        """True values of this sample plus its noise, quantized (what the sensor reads)."""
        true = np.vstack([np.asarray(getattr(meas, q), dtype=float) for q in QUANTITIES])
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, _NOISE_STREAM,
                                                            int(meas.step)]))
        noisy = true + self.sigma * rng.standard_normal(true.shape)
        noisy[self._v_t_row] = np.maximum(noisy[self._v_t_row], 0.0)
        q = self.quantum
        return np.where(q > 0.0, np.round(noisy / np.where(q > 0.0, q, 1.0)) * q, noisy)

    def _stored(self, step: int) -> np.ndarray:
        if step in self._history:
            return self._history[step]
        earlier = [s for s in self._history if s <= step]  # a step skipped: the last before it
        return self._history[max(earlier) if earlier else min(self._history)]

    def _delivered(self, k: int) -> np.ndarray:
        if k == 0 or not self.drop_probability.any():
            return self._all
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, _DROP_STREAM, k]))
        return rng.random(self.m) >= self.drop_probability


def describe(config: Mapping) -> str:
    """One line for logs: what the sensors do."""
    if not config:
        return "ideal sensors (no noise, latency or drops)"
    parts = [f"seed {config.get('seed', 0)}"]
    noise = config.get("noise", {})
    if noise:
        parts.append("noise " + ", ".join(f"{q} {v:g}" for q, v in noise.items() if v))
    for key in ("latency_samples", "drop_probability"):
        if config.get(key):
            parts.append(f"{key} {config[key]:g}")
    if config.get("machines"):
        parts.append(f"{len(config['machines'])} machine override(s)")
    return "sensors: " + "; ".join(parts)

