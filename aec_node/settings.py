"""Controller tunables with their defaults: the one place for controller parameter defaults.

The ROS node declares one ROS parameter per leaf (dotted names, e.g. ``aec.c1``) from
:func:`flatten_settings`; offline runs and tests build :class:`ControllerSettings` from a
nested or dotted dict with :func:`settings_from_dict`. ``config/controllers.yaml`` holds the
values used for the paper's runs. Why each default is what it is: docs/controllers.md.
A plug-in controller kind's own tunables are a section under its name (``pss.k``), validated
by the dataclass it gives (its ``settings_schema``, aec_node.kinds), unknown keys refused
like everywhere else; ``ControllerSettings.section(kind)`` gives any kind's section.
All quantities per unit on the system base, ω in rad/s (deviation), angles in rad, time in s.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

import yaml

from aec_node import kinds as controller_kinds
from spm_sim.sensors import STANDARD_SIGMA

LOG = logging.getLogger(__name__)

ESTIMATOR_KINDS = ("plant", "algebraic", "ekf")
# estimator.source is the old name of estimator.kind (kept working; docs/estimators.md)
LEGACY_E_Q_SOURCES = {"measured": "plant", "algebraic": "algebraic"}
EKF_INITIAL = ("algebraic", "given")
EKF_FIELD_INPUTS = ("measured", "command")
EQUILIBRIUM_SOURCES = ("first_sample", "explicit", "given")
INITIAL_ESTIMATES = ("zero", "nominal", "given")
ON_REJECT = ("hold", "zero")
ANTI_WINDUP = ("off", "freeze")
LIMIT_MODES = ("symmetric", "ceiling", "forcing")


@dataclass(frozen=True)
class EstimatorSettings:
    """Where E'_q (and E'_d, I_d, I_q) come from."""

    # "plant": the plant's E'_q in the measurement (ideal estimator, the paper's runs);
    # "algebraic": solved from P_e, Q_e, V_t, δ̃ with the nominal x'_d, x'_q (eq. 1 inverted);
    # "ekf": extended Kalman filter on the machine's own flux equations (aec_node/ekf.py).
    kind: str = "plant"
    # Old name of `kind` ("measured" = plant, "algebraic"); "" = not given. Mapped onto kind
    # when the settings are built, so the code reads only `kind`.
    source: str = ""
    # Below this V_t the currents (P, Q)/V_t are meaningless (bolted fault at the terminal).
    v_t_min: float = 1.0e-3

    def __post_init__(self) -> None:
        if not self.source:
            return
        if self.source not in LEGACY_E_Q_SOURCES:
            raise ValueError(f"controller settings: estimator.source '{self.source}' not in "
                             f"{tuple(LEGACY_E_Q_SOURCES)} (it is the old name of "
                             f"estimator.kind: {ESTIMATOR_KINDS})")
        kind = LEGACY_E_Q_SOURCES[self.source]
        if self.kind not in ("plant", kind):  # "plant" is kind's default: not given
            raise ValueError(f"controller settings: estimator.source '{self.source}' (old name "
                             f"of estimator.kind) contradicts estimator.kind '{self.kind}'")
        LOG.info("estimator.source '%s' is the old name of estimator.kind '%s'", self.source,
                 kind)
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "source", "")


@dataclass(frozen=True)
class EkfSettings:
    """The EKF E'_q source (aec_node/ekf.py, docs/estimators.md): its noise model and guards."""

    # Measurement noise the filter assumes, σ: V_t pu, δ̃ rad, P_e and Q_e per unit of the
    # machine's own rating, E_fd pu. Defaults: the sensors' cited standard values.
    sigma_v_t: float = STANDARD_SIGMA["v_t"]
    sigma_delta_rel: float = STANDARD_SIGMA["delta_rel"]
    sigma_p_e: float = STANDARD_SIGMA["p_e"]
    sigma_q_e: float = STANDARD_SIGMA["q_e"]
    sigma_e_fd: float = STANDARD_SIGMA["e_fd"]
    # Process noise: intensity of white model error on dE'_q/dt and dE'_d/dt, pu/√s
    # (parameter errors, saturation, discretization); tuned in docs/estimators.md.
    q_e_q: float = 0.01
    q_e_d: float = 0.01
    # Initial state: "algebraic" (eq. 1 solved from the first sample) or "given" (below).
    initial: str = "algebraic"
    e_q_prime0: float = math.nan
    e_d_prime0: float = math.nan
    p0_e_q: float = 0.05  # initial σ of E'_q, pu; also what a covariance reset adds
    p0_e_d: float = 0.05
    # E_fd input of the flux equation: "measured" (the machine's field voltage, the
    # measurement's e_fd) or "command" (E_fd0 + applied u: exact only when the plant applies
    # u as an E_fd offset, exciter_input direct_efd).
    field_input: str = "measured"
    # A sample whose normalized innovation squared exceeds the gate is rejected (state
    # untouched): χ²(2 dof) at 1 - 1e-6.
    gate: float = 27.63
    reset_after: int = 5  # consecutive rejections -> covariance reset (data, not a spike)
    # Diverged while the mean NIS over the last nis_window samples exceeds nis_diverged
    # (expected 2); the controller then holds or zeroes its output (guard.on_reject).
    nis_window: int = 50
    nis_diverged: float = 10.0


@dataclass(frozen=True)
class InputGuardSettings:
    """Ranges outside which a measurement is rejected (never reaches a controller's state)."""

    v_t_max: float = 2.0  # V_t must be in (0, v_t_max]
    omega_max: float = 50.0  # |ω| in rad/s (~13% of ω_s: far beyond any synchronous swing)
    delta_rel_max: float = math.pi  # |δ̃| in rad
    power_max: float = 100.0  # |P_e|, |Q_e| in pu (10 GW on 100 MVA)
    e_q_prime_max: float = 5.0  # |E'_q| in pu
    on_reject: str = "hold"  # "hold": last valid u (STATUS_HELD); "zero": u = 0 (STATUS_ZERO)


@dataclass(frozen=True)
class EquilibriumSettings:
    """The pre-disturbance steady state the controllers regulate to."""

    # "first_sample": captured from the first valid measurement (step 0 is the power-flow
    # equilibrium in the lockstep); "explicit": only capture_equilibrium() sets it (NOT_READY
    # until then); "given": the values below.
    source: str = "first_sample"
    # first_sample: the equilibrium is the mean of the first `samples` valid samples (u = 0,
    # STATUS_NOT_READY, until then). 1 = the first sample alone (the paper's ideal data);
    # with noisy sensors a single sample leaves a constant error in Ẽ_q (docs/estimators.md).
    samples: int = 1
    v_t: float = math.nan
    delta_rel: float = math.nan
    p_e: float = math.nan
    q_e: float = math.nan
    e_q_prime: float = math.nan  # may stay NaN when the estimator source is "algebraic"


@dataclass(frozen=True)
class AecSettings:
    """Tunables of the paper's AEC (eq. 17, Remark 5)."""

    c1: float = 1.0  # gain on Ẽ_q, u per pu of E'_q deviation
    mu1: float = 0.1  # Lemma-1 smoothing of the λ1 (dV_t/dt) robustifying term, 0 < μ1 < 1
    mu2: float = 0.1  # Lemma-1 smoothing of the λ2 (dθ/dt) term, 0 < μ2 < 1
    # Adaptation gain of each law dϑ̂_k/dt = γ_k Ẽ_q Y_k; 1 = the paper (eq. 17).
    gains: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0)
    # "zero" (no prior knowledge, as the paper claims), "nominal" (ϑ1*..ϑ3* from the nominal
    # parameters, ϑ4 = ϑ5 = 0: λ1, λ2 are unknown) or "given" (theta0 below).
    initial_estimates: str = "zero"
    theta0: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    # With "nominal": ϑ̂_k(0) = nominal_scale_k ϑ_k*. 0 starts law k at zero: ϑ2*'s term exists
    # only through Assumption 1 (13), which the plant contradicts (docs/controllers.md).
    nominal_scale: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0)
    u_max: float = 0.1  # |u| ≤ u_max, pu; 0 or inf = no limit
    # u = output_gain · (eq. 17's u), before the limit: 1 = the paper (u is an E_fd offset);
    # at the AVR summing junction 1/(the exciter's transient gain) undoes the exciter's gain.
    output_gain: float = 1.0
    leakage: float = 0.0  # σ of σ-modification, 1/s: -σ(ϑ̂ - ϑ̂(0)); 0 = the paper
    projection_radius: float = 0.0  # keep ‖ϑ̂ - ϑ̂(0)‖ ≤ r; 0 = off (the paper)
    # "freeze": no adaptation while |u| is limited (conditional integration); "off": the paper
    anti_windup: str = "off"
    # Re-anchoring: the equilibrium values the law regulates to (V_d0, V_q0, E'_q0) follow the
    # measurement through a first-order lag of this time constant, s (a washout of Ẽ_q, Ṽ_c,
    # Ṽ_s); 0 = off: the pre-disturbance equilibrium for ever (the paper).
    reanchor_s: float = 0.0


@dataclass(frozen=True)
class RncSettings:
    """Tunables of the RNM baseline (direct feedback linearization, see aec_node/rnc.py)."""

    # Outer loop on the linearized (ω, ΔP_e) pair, by pole placement per machine from its own
    # H and T'_d0: natural frequency (rad/s) and damping ratio of the closed-loop pair.
    omega_n: float = 6.0
    zeta: float = 0.7
    k_delta: float = 0.0  # optional feedback on Δδ̃ (pu power per rad); 0 = not used
    i_q_min: float = 0.1  # |I_q| floor of the 1/I_q division (condensers have I_q ≈ 0), pu
    # u = output_gain (E_f - E_f0): 1 when u is an E_fd offset (direct_efd); at the AVR
    # summing junction the exciter multiplies u by its own gain, which this can undo.
    output_gain: float = 1.0
    u_max: float = 0.1  # |u| ≤ u_max, pu; 0 or inf = no limit


@dataclass(frozen=True)
class LimitSettings:
    """How u is bounded (aec_node.base.OutputLimit; docs/controllers.md, "Output limits").
    The band is each kind's own u_max (aec.u_max, rnc.u_max)."""

    mode: str = "symmetric"  # symmetric | ceiling | forcing
    forcing_v_t: float = 0.9  # forcing: below this fraction of V_t0 the ceiling is allowed
    forcing_hold_s: float = 0.5  # ... and for this long after V_t is back above it, s
    # forcing: while forcing, u >= forcing_gain (V_t0 - V_t) (a proportional regulator's
    # demand, pu E_fd per pu V_t); 0 = the law's u only
    forcing_gain: float = 0.0


@dataclass(frozen=True)
class ControllerSettings:
    kind: str = "aec"
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    ekf: EkfSettings = field(default_factory=EkfSettings)
    guard: InputGuardSettings = field(default_factory=InputGuardSettings)
    equilibrium: EquilibriumSettings = field(default_factory=EquilibriumSettings)
    aec: AecSettings = field(default_factory=AecSettings)
    rnc: RncSettings = field(default_factory=RncSettings)
    limit: LimitSettings = field(default_factory=LimitSettings)
    # plug-in kinds' sections by kind name (their settings_schema's instances): the one of
    # `kind` always, others when the parameters file has them
    sections: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate_settings(self)

    def section(self, kind: str | None = None) -> Any:
        """The settings of a kind (default: this one's): aec, rnc, a plug-in's section;
        None for a kind without any (none)."""
        kind = kind or self.kind
        if kind in ("aec", "rnc"):
            return getattr(self, kind)
        return self.sections.get(kind)


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(f"controller settings: {message}")


def _positive(value: float) -> bool:
    return math.isfinite(value) and value > 0.0


def validate_settings(s: ControllerSettings) -> None:
    """Clear errors for values the controllers cannot work with."""
    _check(s.kind in controller_kinds.kind_names(),
           f"kind '{s.kind}': {controller_kinds.unknown_kind(s.kind)}")
    if controller_kinds.settings_schema(s.kind) is not None:
        _check(s.kind in s.sections, f"no section for kind '{s.kind}'")
    for name, section in s.sections.items():
        u_max = getattr(section, "u_max", math.nan)
        _check(isinstance(u_max, int | float) and u_max >= 0.0,
               f"{name}.u_max must be >= 0 (0 = no limit), got {u_max!r}")
    _check(s.estimator.kind in ESTIMATOR_KINDS,
           f"estimator.kind '{s.estimator.kind}' not in {ESTIMATOR_KINDS}")
    _check(s.estimator.v_t_min >= 0.0, "estimator.v_t_min must be >= 0")
    validate_ekf(s.ekf)
    g = s.guard
    for name in ("v_t_max", "omega_max", "delta_rel_max", "power_max", "e_q_prime_max"):
        _check(getattr(g, name) > 0.0, f"guard.{name} must be > 0")
    _check(g.on_reject in ON_REJECT, f"guard.on_reject '{g.on_reject}' not in {ON_REJECT}")
    eq = s.equilibrium
    _check(eq.source in EQUILIBRIUM_SOURCES,
           f"equilibrium.source '{eq.source}' not in {EQUILIBRIUM_SOURCES}")
    _check(eq.samples >= 1, "equilibrium.samples must be >= 1")
    if eq.source == "given":
        for name in ("v_t", "delta_rel", "p_e", "q_e"):
            _check(math.isfinite(getattr(eq, name)),
                   f"equilibrium.{name} must be given when equilibrium.source is 'given'")
        _check(s.estimator.kind != "plant" or math.isfinite(eq.e_q_prime),
               "equilibrium.e_q_prime must be given with estimator.kind 'plant'")
    a = s.aec
    _check(_positive(a.c1), "aec.c1 must be > 0 (Remark 5)")
    for name in ("mu1", "mu2"):
        _check(_positive(getattr(a, name)), f"aec.{name} must be > 0 (Remark 5)")
        if getattr(a, name) >= 1.0:
            LOG.warning("aec.%s = %g: the paper asks for a small constant < 1", name,
                        getattr(a, name))
    _check(len(a.gains) == 5 and all(x >= 0.0 and math.isfinite(x) for x in a.gains),
           "aec.gains must be 5 finite values >= 0")
    _check(a.initial_estimates in INITIAL_ESTIMATES,
           f"aec.initial_estimates '{a.initial_estimates}' not in {INITIAL_ESTIMATES}")
    _check(len(a.theta0) == 5 and all(math.isfinite(x) for x in a.theta0),
           "aec.theta0 must be 5 finite values")
    _check(len(a.nominal_scale) == 5 and all(math.isfinite(x) for x in a.nominal_scale),
           "aec.nominal_scale must be 5 finite values")
    _check(a.u_max >= 0.0, "aec.u_max must be >= 0 (0 = no limit)")
    _check(_positive(a.output_gain), "aec.output_gain must be > 0")
    _check(a.leakage >= 0.0 and math.isfinite(a.leakage), "aec.leakage must be >= 0")
    _check(a.projection_radius >= 0.0, "aec.projection_radius must be >= 0 (0 = off)")
    _check(a.anti_windup in ANTI_WINDUP,
           f"aec.anti_windup '{a.anti_windup}' not in {ANTI_WINDUP}")
    _check(a.reanchor_s >= 0.0 and math.isfinite(a.reanchor_s),
           "aec.reanchor_s must be >= 0 (0 = off)")
    r = s.rnc
    _check(_positive(r.omega_n), "rnc.omega_n must be > 0")
    _check(_positive(r.zeta), "rnc.zeta must be > 0")
    _check(r.k_delta >= 0.0, "rnc.k_delta must be >= 0")
    _check(_positive(r.i_q_min), "rnc.i_q_min must be > 0")
    _check(_positive(r.output_gain), "rnc.output_gain must be > 0")
    _check(r.u_max >= 0.0, "rnc.u_max must be >= 0 (0 = no limit)")
    lim = s.limit
    _check(lim.mode in LIMIT_MODES, f"limit.mode '{lim.mode}' not in {LIMIT_MODES}")
    _check(0.0 < lim.forcing_v_t <= 1.0, "limit.forcing_v_t must be in (0, 1]")
    _check(lim.forcing_hold_s >= 0.0 and math.isfinite(lim.forcing_hold_s),
           "limit.forcing_hold_s must be >= 0")
    _check(lim.forcing_gain >= 0.0 and math.isfinite(lim.forcing_gain),
           "limit.forcing_gain must be >= 0")
    _check(lim.mode == "symmetric" or eq.source != "given",
           f"limit.mode {lim.mode} needs the equilibrium's E_fd: equilibrium.source "
           f"first_sample or explicit")


def validate_ekf(e: EkfSettings) -> None:
    for name in ("sigma_v_t", "sigma_delta_rel", "sigma_p_e", "sigma_q_e", "sigma_e_fd",
                 "q_e_q", "q_e_d"):
        _check(math.isfinite(getattr(e, name)) and getattr(e, name) >= 0.0,
               f"ekf.{name} must be >= 0")
    _check(e.sigma_p_e > 0.0 and e.sigma_q_e > 0.0, "ekf.sigma_p_e and ekf.sigma_q_e must be > 0")
    _check(e.initial in EKF_INITIAL, f"ekf.initial '{e.initial}' not in {EKF_INITIAL}")
    if e.initial == "given":
        _check(math.isfinite(e.e_q_prime0) and math.isfinite(e.e_d_prime0),
               "ekf.e_q_prime0 and ekf.e_d_prime0 must be given with ekf.initial 'given'")
    _check(_positive(e.p0_e_q) and _positive(e.p0_e_d), "ekf.p0_e_q, ekf.p0_e_d must be > 0")
    _check(e.field_input in EKF_FIELD_INPUTS,
           f"ekf.field_input '{e.field_input}' not in {EKF_FIELD_INPUTS}")
    _check(_positive(e.gate), "ekf.gate must be > 0")
    _check(e.reset_after >= 1 and e.nis_window >= 1, "ekf.reset_after, ekf.nis_window must be >= 1")
    _check(_positive(e.nis_diverged), "ekf.nis_diverged must be > 0")


_GROUPS = {
    "estimator": EstimatorSettings,
    "ekf": EkfSettings,
    "guard": InputGuardSettings,
    "equilibrium": EquilibriumSettings,
    "aec": AecSettings,
    "rnc": RncSettings,
    "limit": LimitSettings,
}


def _nest_dotted(values: dict[str, Any]) -> dict[str, Any]:
    """{'aec.c1': 2} -> {'aec': {'c1': 2}}; nested input passes through (merged)."""
    nested: dict[str, Any] = {}
    for key, value in values.items():
        head, _, rest = str(key).partition(".")
        if rest:
            nested.setdefault(head, {})
            if not isinstance(nested[head], dict):
                raise ValueError(f"controller settings: '{head}' is both a value and a group")
            nested[head].update(_nest_dotted({rest: value}))
        elif isinstance(value, dict) and head in nested:
            nested[head].update(_nest_dotted(value))
        else:
            nested[head] = _nest_dotted(value) if isinstance(value, dict) else value
    return nested


def _coerce(name: str, default: Any, value: Any) -> Any:
    """Value of the default's type (ROS gives lists for arrays, ints for whole doubles)."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"controller settings: '{name}' must be true or false, got "
                             f"{value!r}")
        return value
    if isinstance(default, tuple):
        return tuple(float(x) for x in value)
    if isinstance(default, int):  # counts (ROS: integer parameters)
        if isinstance(value, bool) or not float(value).is_integer():
            raise ValueError(f"controller settings: '{name}' must be a whole number, got "
                             f"{value!r}")
        return int(value)
    if isinstance(default, float):
        if value is None:  # YAML null: unset (NaN is the "not given" marker)
            return math.nan
        return float(value)
    if isinstance(default, str):
        return str(value)
    raise ValueError(f"controller settings: cannot set '{name}'")


def _group_from_dict(cls: type, prefix: str, values: dict[str, Any]) -> Any:
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f"controller settings: unknown key(s) {[prefix + k for k in unknown]}"
                         f"; known: {sorted(prefix + k for k in known)}")
    default = cls()
    try:
        return replace(default, **{k: _coerce(prefix + k, getattr(default, k), v)
                                   for k, v in values.items()})
    except (TypeError, ValueError) as exc:  # a plug-in schema's own check, said as ours
        if str(exc).startswith("controller settings:"):
            raise
        raise ValueError(f"controller settings: {prefix.rstrip('.')}: {exc}") from exc


def _plugin_sections(nested: dict[str, Any], kind: str) -> dict[str, Any]:
    """The plug-in kinds' sections of a settings dict (popped from it), each validated by
    its kind's schema; the one of ``kind`` from its defaults when not given."""
    sections = {}
    for name in [k for k in nested if k in controller_kinds.kind_names()]:
        schema = controller_kinds.settings_schema(name)
        if schema is None:
            continue  # a built-in kind: its groups are above
        group = nested.pop(name) or {}
        if not isinstance(group, dict):
            raise ValueError(f"controller settings: '{name}' must be a mapping")
        sections[name] = _group_from_dict(schema, f"{name}.", group)
    if kind in controller_kinds.kind_names() and kind not in sections:
        schema = controller_kinds.settings_schema(kind)
        if schema is not None:
            sections[kind] = _group_from_dict(schema, f"{kind}.", {})
    return dict(sorted(sections.items()))


def settings_from_dict(values: dict[str, Any] | ControllerSettings | None) -> ControllerSettings:
    """Settings from a nested dict ({'aec': {'c1': 2}}) or dotted keys ({'aec.c1': 2}).

    Missing keys keep their defaults; unknown keys are an error (typos must not pass silently).
    """
    if values is None:
        return ControllerSettings()
    if isinstance(values, ControllerSettings):
        return values
    nested = _nest_dotted(dict(values))
    groups = {}
    for name, cls in _GROUPS.items():
        group = nested.pop(name, {}) or {}
        if not isinstance(group, dict):
            raise ValueError(f"controller settings: '{name}' must be a mapping")
        groups[name] = _group_from_dict(cls, f"{name}.", group)
    kind = str(nested.pop("kind", ControllerSettings.kind))
    sections = _plugin_sections(nested, kind)
    if nested:
        raise ValueError(f"controller settings: unknown key(s) {sorted(nested)}; groups "
                         f"{sorted(_GROUPS)} and the sections of the installed controller "
                         f"kinds {list(controller_kinds.kind_names())}")
    return ControllerSettings(kind=kind, sections=sections, **groups)


def flatten_settings(settings: ControllerSettings | None = None) -> dict[str, Any]:
    """Dotted name -> value (lists for tuples), e.g. for declaring ROS parameters."""
    settings = settings or ControllerSettings()
    flat: dict[str, Any] = {"kind": settings.kind}
    groups = [(name, getattr(settings, name)) for name in _GROUPS]
    for name, group in [*groups, *settings.sections.items()]:
        assert is_dataclass(group)
        for key, value in asdict(group).items():
            flat[f"{name}.{key}"] = list(value) if isinstance(value, tuple) else value
    return flat


def section_defaults(kind: str) -> dict[str, Any]:
    """Dotted name -> default of a plug-in kind's section (e.g. for declaring its ROS
    parameters); empty for the built-in kinds (flatten_settings has theirs)."""
    schema = controller_kinds.settings_schema(kind)
    if schema is None:
        return {}
    return {f"{kind}.{key}": list(value) if isinstance(value, tuple) else value
            for key, value in asdict(schema()).items()}


def load_parameters_file(path: str | Path, node_name: str = "/**") -> ControllerSettings:
    """Settings from a ROS 2 parameters file (``<node>: ros__parameters: {...}``).

    Values under ``/**`` apply to every node; values under ``node_name`` override them.
    """
    return settings_for_node(read_parameters_file(path), node_name)


def read_parameters_file(path: str | Path) -> dict[str, Any]:
    """The parsed document of a ROS 2 parameters file (for settings_for_node)."""
    return yaml.safe_load(Path(path).read_text()) or {}


def settings_for_node(document: dict[str, Any], node_name: str = "/**") -> ControllerSettings:
    """One node's settings from a parsed parameters file (see load_parameters_file)."""
    merged: dict[str, Any] = {}
    for key in ("/**", node_name):
        section = document.get(key, {}) or {}
        params = section.get("ros__parameters", {}) or {}
        merged.update(_flatten_nested(params))
    return settings_from_dict(merged)


def _flatten_nested(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten_nested(value, name + "."))
        else:
            flat[name] = value
    return flat
