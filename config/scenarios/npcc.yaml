# The NPCC 140-bus, 48-machine test system with its PSS/E dyr data (27 GENROU and 21 GENCLS
# machines, 24 IEEEX1 exciters, 29 TGOV1 governors; config/grids/README.md): a three-phase
# fault at bus 30 at 1.0 s, cleared 100 ms later by removing it. The AEC (or RNC) is the
# excitation system of each machine that has one; kind none keeps the dyr's exciters.
name: npcc
description: NPCC 48 machines, three-phase fault at bus 30, 1.0 s to 1.1 s
case: {raw: ../grids/npcc/npcc.raw, dyr: ../grids/npcc/npcc_full.dyr}
dynamics: dyr
exciter_input: controller_es
load_model: {kind: impedance}
h: 0.01
dt_control: 0.01
t_end: 10.0
controllers: {default: aec}
events:
  - {t: 1.0, kind: bus_fault, bus: 30, r: 0.0, x: 0.01}
  - {t: 1.1, kind: fault_clear, bus: 30}
