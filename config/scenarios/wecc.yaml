# The WECC 179-bus, 29-machine system with ANDES's PSS/E dyr data (GENROU machines, EXST1,
# ESST3A and ESDC2A exciters, ST2CUT and IEEEST stabilizers, IEEEG1 governors;
# config/grids/README.md): a three-phase fault at bus 10 at 1.0 s, cleared 100 ms later by
# removing it. The AEC (or RNC) is each machine's excitation system; kind none keeps the dyr's
# exciters and stabilizers. Several exciters' data have nominal limits (EXST1 V_RMAX 9999),
# so the shipped forcing limit lets u reach tens of pu there (docs/cases.md, "Shipped grids").
name: wecc
description: WECC 29 machines with its dyr, three-phase fault at bus 10, 1.0 s to 1.1 s
case: {raw: ../grids/wecc/wecc.raw, dyr: ../grids/wecc/wecc_full.dyr}
dynamics: dyr
exciter_input: controller_es
load_model: {kind: impedance}
h: 0.01
dt_control: 0.01
t_end: 10.0
controllers: {default: aec}
events:
  - {t: 1.0, kind: bus_fault, bus: 10, r: 0.0, x: 0.01}
  - {t: 1.1, kind: fault_clear, bus: 10}
