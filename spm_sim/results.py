"""Recorded runs: every control sample of a simulation in arrays, saved as npz + JSON.

File format (`Results.save(path)` writes `<path>.npz` and `<path>.json`):
  <path>.npz  arrays, sample-major (K samples, m machines, N buses), system base:
     t (K) s; delta, omega, e_d_prime, e_q_prime, e_fd, p_e, q_e, v_t, theta, u (K, m)
     [rad, rad/s, pu ...; theta = terminal bus angle]; bus_v, bus_theta (K, N);
     machine_buses (m), bus_numbers (N); metadata (0-d str array: the JSON below)
  <path>.json metadata: scenario name and file, machine_model, exciter_input, h, dt_control,
     t_end, events applied [(t, description)], diverged (null or {t, machines, reason}),
     solver stats, units {angle: rad, omega: rad/s, power: pu on 100 MVA, voltage: pu}.
`Results.load(path)` reads the npz (the JSON copy is for people and other tools).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MACHINE_FIELDS = ("delta", "omega", "e_d_prime", "e_q_prime", "e_fd", "p_e", "q_e", "v_t",
                  "theta", "u")
BUS_FIELDS = ("bus_v", "bus_theta")


@dataclass
class Results:
    t: np.ndarray
    machine: dict[str, np.ndarray]  # name -> (K, m)
    bus: dict[str, np.ndarray]  # name -> (K, N)
    machine_buses: np.ndarray
    bus_numbers: np.ndarray
    metadata: dict = field(default_factory=dict)

    def __getattr__(self, name: str) -> np.ndarray:
        # r.omega, r.bus_v, ... as shorthands for the dicts
        for d in ("machine", "bus"):
            table = self.__dict__.get(d, {})
            if name in table:
                return table[name]
        raise AttributeError(name)

    @property
    def diverged(self) -> dict | None:
        return self.metadata.get("diverged")

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        if p.suffix == ".npz":
            p = p.with_suffix("")
        p.parent.mkdir(parents=True, exist_ok=True)
        meta = json.dumps(self.metadata, indent=1, default=_json_default)
        np.savez_compressed(p.with_suffix(".npz"), t=self.t, machine_buses=self.machine_buses,
                            bus_numbers=self.bus_numbers, metadata=np.array(meta),
                            **self.machine, **self.bus)
        p.with_suffix(".json").write_text(meta + "\n")
        return p.with_suffix(".npz")

    @classmethod
    def load(cls, path: str | Path) -> Results:
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_suffix(".npz")
        with np.load(p) as z:
            return cls(t=z["t"], machine={k: z[k] for k in MACHINE_FIELDS if k in z},
                       bus={k: z[k] for k in BUS_FIELDS if k in z},
                       machine_buses=z["machine_buses"], bus_numbers=z["bus_numbers"],
                       metadata=json.loads(str(z["metadata"])))


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class Recorder:
    """Preallocated arrays for a run of known length (memory fixed up front)."""

    def __init__(self, n_samples: int, m: int, n_bus: int):
        self.k = 0
        self.t = np.full(n_samples, np.nan)
        self.machine = {f: np.full((n_samples, m), np.nan) for f in MACHINE_FIELDS}
        self.bus = {f: np.full((n_samples, n_bus), np.nan) for f in BUS_FIELDS}

    def record(self, snap) -> None:
        k = self.k
        self.t[k] = snap.t
        for f in ("delta", "omega", "e_d_prime", "e_q_prime", "e_fd", "p_e", "q_e", "v_t", "u"):
            self.machine[f][k] = getattr(snap, f)
        self.machine["theta"][k] = snap.theta_t
        self.bus["bus_v"][k] = snap.bus_v
        self.bus["bus_theta"][k] = snap.bus_theta
        self.k += 1

    def results(self, machine_buses: np.ndarray, bus_numbers: np.ndarray,
                metadata: dict) -> Results:
        k = self.k
        return Results(t=self.t[:k].copy(),
                       machine={f: v[:k].copy() for f, v in self.machine.items()},
                       bus={f: v[:k].copy() for f, v in self.bus.items()},
                       machine_buses=machine_buses, bus_numbers=bus_numbers, metadata=metadata)
