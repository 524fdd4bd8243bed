# Test data for the SMIB case in test/data/smib: machine 0 a typical round-rotor unit on a
# 100 MVA base (values in the range of Anderson & Fouad's F9 set), machine 1 the "stiff bus":
# huge H (its speed hardly moves) and tiny reactances.
machine_types:
  unit: {xd: 1.6, xq: 1.5, xd_p: 0.25, xq_p: 0.4, Td0_p: 6.0, Tq0_p: 0.5, H: 4.0, D: 0.0}
units:
  - {gen: 0, bus: 1, mva: 100, type: unit, exciter: none}
  - {gen: 1, bus: 3, mva: 100, xd: 0.002, xq: 0.0019, xd_p: 0.001, xq_p: 0.0011,
     Td0_p: 6.0, Tq0_p: 0.5, H: 1.0e+7, D: 0.0, exciter: none}
