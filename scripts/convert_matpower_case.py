"""Write a MATPOWER-format case (PYPOWER's copy) as the CSV tables of config/<case>/.

Usage: .venv/bin/python scripts/convert_matpower_case.py [case118] [out_dir]

PYPOWER's case118 holds the same data as MATPOWER's case118.m (IEEE 118-bus test case,
R. Christie, U. of Washington power systems test case archive, 1993). pandapower's copy is
not used: its base kV at buses 68 and 116 differ and turn four lines into transformers.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from spm_sim.case import write_case_dir  # noqa: E402


def main(argv: list[str]) -> None:
    name = argv[1] if len(argv) > 1 else "case118"
    out = Path(argv[2]) if len(argv) > 2 else ROOT / "config" / name
    ppc = getattr(importlib.import_module(f"pypower.{name}"), name)()
    write_case_dir(
        out,
        base_mva=float(ppc["baseMVA"]),
        bus=ppc["bus"],
        gen=ppc["gen"],
        branch=ppc["branch"],
        name=name,
        source=f"PYPOWER 5.1 pypower.{name} (same data as MATPOWER {name}.m)",
    )


if __name__ == "__main__":
    main(sys.argv)
