"""Static loads from the power-flow operating point: constant impedance (default) or ZIP.

ZIP: P(V) = P0 [p_z (V/V0)^2 + p_i (V/V0) + p_p], likewise Q with q_z, q_i, q_p.
The Z part goes into Ybus as a shunt admittance (P0 - jQ0)/V0^2. The I and P parts are
nonlinear current injections I = φ(V)·(P0 - jQ0)·V with φ = 1/(V0 V) (constant current) and
φ = 1/V^2 (constant power); below v_low the constant-power part turns into a constant
impedance (φ = 1/v_low^2), as PSS/E's PQBRAK and ANDES' PQ model do, so faults stay solvable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ZIP_KEYS = ("p_z", "p_i", "p_p", "q_z", "q_i", "q_p")


@dataclass
class LoadModel:
    """Per-bus load (system base, arrays over all buses)."""

    p0: np.ndarray
    q0: np.ndarray
    v0: np.ndarray
    frac: dict[str, float]
    v_low: float = 0.7
    scale: np.ndarray | None = None  # remaining fraction after load shedding, per bus

    def __post_init__(self) -> None:
        if self.scale is None:
            self.scale = np.ones_like(self.p0)
        nz = np.flatnonzero((self.p0 != 0) | (self.q0 != 0))
        self.nl_buses = nz if self.has_nonlinear else np.zeros(0, dtype=int)

    @classmethod
    def from_spec(cls, spec: dict, p0: np.ndarray, q0: np.ndarray, v0: np.ndarray) -> LoadModel:
        kind = spec.get("kind", "impedance")
        if kind == "impedance":
            frac = {"p_z": 1.0, "p_i": 0.0, "p_p": 0.0, "q_z": 1.0, "q_i": 0.0, "q_p": 0.0}
        else:
            frac = {k: float(spec.get(k, 0.0)) for k in ZIP_KEYS}
        return cls(p0=p0.copy(), q0=q0.copy(), v0=v0.copy(), frac=frac,
                   v_low=float(spec.get("v_low", 0.7)))

    @property
    def has_nonlinear(self) -> bool:
        f = self.frac
        return any(f[k] != 0.0 for k in ("p_i", "p_p", "q_i", "q_p"))

    def shunt(self) -> np.ndarray:
        """Constant-impedance part as bus shunt admittances (complex, per bus)."""
        f = self.frac
        return self.scale * (f["p_z"] * self.p0 - 1j * f["q_z"] * self.q0) / self.v0**2

    def shed(self, bus_row: int, fraction: float) -> None:
        self.scale[bus_row] *= 1.0 - fraction

    def currents(self, vr: np.ndarray, vi: np.ndarray) -> tuple[np.ndarray, ...]:
        """Nonlinear load currents drawn at nl_buses and their derivatives
        (ir, ii, dir/dvr, dir/dvi, dii/dvr, dii/dvi); vr, vi at nl_buses."""
        b = self.nl_buses
        f = self.frac
        sc = self.scale[b]
        v2 = vr * vr + vi * vi
        v = np.sqrt(v2)
        v0 = self.v0[b]
        # constant current: φ = 1/(V0 V), dφ/dV = -1/(V0 V^2)
        phi_i = 1.0 / (v0 * v)
        dphi_i = -phi_i / v
        # constant power: φ = 1/V^2 above v_low, 1/v_low^2 below
        low = v < self.v_low
        phi_p = np.where(low, 1.0 / self.v_low**2, 1.0 / v2)
        dphi_p = np.where(low, 0.0, -2.0 / (v2 * v))
        pa = sc * self.p0[b]
        qa = sc * self.q0[b]
        # P-channel and Q-channel weights (φ_P for active, φ_Q for reactive)
        wp = f["p_i"] * phi_i + f["p_p"] * phi_p
        wq = f["q_i"] * phi_i + f["q_p"] * phi_p
        dwp = f["p_i"] * dphi_i + f["p_p"] * dphi_p
        dwq = f["q_i"] * dphi_i + f["q_p"] * dphi_p
        # I = conj(S/V) = (P - jQ) V/|V|^2 scaled: I_r = wp P vr + wq Q vi, I_i = wp P vi - wq Q vr
        ir = wp * pa * vr + wq * qa * vi
        ii = wp * pa * vi - wq * qa * vr
        dv_dvr = vr / v
        dv_dvi = vi / v
        g_r = dwp * pa * vr + dwq * qa * vi  # d ir / dV
        g_i = dwp * pa * vi - dwq * qa * vr  # d ii / dV
        return (ir, ii,
                wp * pa + g_r * dv_dvr, wq * qa + g_r * dv_dvi,
                -wq * qa + g_i * dv_dvr, wp * pa + g_i * dv_dvi)
