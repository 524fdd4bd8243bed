# Kundur's two-area, four-machine system (P. Kundur, Power System Stability and Control,
# 1994, Example 12.6) as ANDES distributes it in PSS/E raw and dyr (GENROU machines, EXDC2
# exciters, TGOV1 governors; config/grids/README.md): a three-phase fault at bus 8, the middle
# of the tie between the areas, at 1.0 s, cleared 100 ms later by removing it. The AEC (or
# RNC) is each machine's excitation system; kind none keeps the dyr's exciters. The dyr's last
# record, ANDES's own 'Toggle' event (a line trip), is dropped: this file's events replace it.
name: kundur
description: Kundur two-area, three-phase fault at bus 8, 1.0 s to 1.1 s
case: {raw: ../grids/kundur/kundur.raw, dyr: ../grids/kundur/kundur_full.dyr,
       drop_unsupported: true}
dynamics: dyr
exciter_input: controller_es
load_model: {kind: impedance}
h: 0.01
dt_control: 0.01
t_end: 10.0
controllers: {default: aec}
events:
  - {t: 1.0, kind: bus_fault, bus: 8, r: 0.0, x: 0.01}
  - {t: 1.1, kind: fault_clear, bus: 8}
