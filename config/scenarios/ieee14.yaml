# The IEEE 14-bus system with ANDES's PSS/E dyr data (5 GENROU machines, ESST3A and EXST1
# exciters, ST2CUT and IEEEST stabilizers, TGOV1 and IEEEG1 governors; config/grids/README.md):
# a three-phase fault at bus 4 at 1.0 s, cleared 100 ms later by removing it. The AEC (or
# RNC) is each machine's excitation system; kind none keeps the dyr's exciters and
# stabilizers. The dyr's two 'Toggle' records (ANDES's own events) are dropped: this file's
# events replace them. The exciters' data have nominal limits (ESST3A V_MMAX 99, EXST1 V_RMAX
# 9999), so the shipped forcing limit lets u reach tens of pu (docs/cases.md, "Shipped grids").
name: ieee14
description: IEEE 14 with its dyr, three-phase fault at bus 4, 1.0 s to 1.1 s
case: {raw: ../grids/ieee14/ieee14.raw, dyr: ../grids/ieee14/ieee14.dyr,
       drop_unsupported: true}
dynamics: dyr
exciter_input: controller_es
load_model: {kind: impedance}
h: 0.01
dt_control: 0.01
t_end: 10.0
controllers: {default: aec}
events:
  - {t: 1.0, kind: bus_fault, bus: 4, r: 0.0, x: 0.01}
  - {t: 1.1, kind: fault_clear, bus: 4}
