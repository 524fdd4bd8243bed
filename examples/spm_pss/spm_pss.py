"""A speed-input power-system stabilizer as an spm_aec controller kind ("pss").

The classic IEEE PSS1A structure without its torsional filter (IEEE Std 421.5-2016, 9.2;
P. Kundur, "Power System Stability and Control", 1994, 12.5): the machine's own speed
deviation in pu through a gain, a washout and two lead-lag stages,

    u = K · sT_w/(1 + sT_w) · (1 + sT_1)/(1 + sT_2) · (1 + sT_3)/(1 + sT_4) · ω/ω_s,

each stage discretized with the bilinear (Tustin) rule at the sampling period, one state
per stage. It acts beside the unit's exciter (replaces_exciter = False): u enters at the
AVR summing junction (exciter_input avr_summing or controller_es) or on top of E_fd0
(direct_efd). The base class limits |u| to u_max.
"""

from __future__ import annotations

from dataclasses import dataclass

from aec_node.base import ControllerKind
from spm_sim.units import OMEGA_S


@dataclass(frozen=True)
class PssSettings:
    """The section ``pss:`` of the controllers' parameters file."""

    k: float = 10.0  # gain, pu of u per pu of speed
    t_w: float = 3.0  # washout time constant, s
    t_1: float = 0.15  # first lead-lag: lead, lag, s
    t_2: float = 0.05
    t_3: float = 0.15  # second lead-lag
    t_4: float = 0.05
    u_max: float = 0.1  # |u| limit, pu (0 = none)

    def __post_init__(self) -> None:
        if not all(t > 0 for t in (self.t_w, self.t_2, self.t_4)):
            raise ValueError("t_w, t_2 and t_4 must be > 0")


class SpeedPss(ControllerKind):
    kind = "pss"
    settings_schema = PssSettings
    replaces_exciter = False
    state_label = "pss_z"

    def setup(self) -> None:
        s, c = self.section, 2.0 / self.dt  # (n1 s + n0)/(d1 s + d0) per stage
        self.stages = [_tustin(n, d, c) for n, d in (
            ((s.t_w, 0.0), (s.t_w, 1.0)), ((s.t_1, 1.0), (s.t_2, 1.0)),
            ((s.t_3, 1.0), (s.t_4, 1.0)))]
        self.z = [0.0, 0.0, 0.0]  # one state per stage (transposed direct form II)

    def control(self, m, est) -> float:
        x = self.section.k * m.omega / OMEGA_S
        for i, (b0, b1, a1) in enumerate(self.stages):
            y = b0 * x + self.z[i]
            self.z[i] = b1 * x - a1 * y
            x = y
        return x

    def internal_state(self):
        return list(self.z)

    def set_internal_state(self, xi) -> None:
        self.z = [float(v) for v in xi]

    def diagnostics(self) -> dict:
        return {**super().diagnostics(), "estimates": list(self.z)}


def _tustin(num: tuple[float, float], den: tuple[float, float], c: float
            ) -> tuple[float, float, float]:
    """(b0, b1, a1) of a first-order stage with s = c (z - 1)/(z + 1), normalized by a0."""
    (n1, n0), (d1, d0) = num, den
    a0 = d1 * c + d0
    return (n1 * c + n0) / a0, (n0 - n1 * c) / a0, (d0 - d1 * c) / a0
