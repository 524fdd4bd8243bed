name: case118
base_mva: 100.0
source: PYPOWER 5.1 pypower.case118 (same data as MATPOWER case118.m)
