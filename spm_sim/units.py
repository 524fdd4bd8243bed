"""Per-unit bases and physical constants: the one place for these facts.

Everything in the numerics and on the wire is per unit on the system base, angles in rad,
time in s. Machine data are given on their own MVA base and converted once when loaded.
"""

import math

F_NOMINAL_HZ = 60.0  # case118 is a North American (60 Hz) system
OMEGA_S = 2.0 * math.pi * F_NOMINAL_HZ  # synchronous speed, rad/s
S_BASE_MVA = 100.0  # MATPOWER case118 baseMVA


def machine_to_system_impedance(z_machine_pu: float, machine_mva: float) -> float:
    """Impedance (or reactance) from the machine base to the system base."""
    return z_machine_pu * S_BASE_MVA / machine_mva


def machine_to_system_inertia(h_machine_s: float, machine_mva: float) -> float:
    """Inertia constant H (MW*s/MVA) from the machine base to the system base."""
    return h_machine_s * machine_mva / S_BASE_MVA
