# Three-phase fault at the load bus 2 for 150 ms (test/test_controllers_spm.py).
name: controllers_two_machine_fault_bus2
case: .
dynamics: dynamics.yaml
machine_model: two_axis
exciter_input: avr_summing
load_model: {kind: impedance}
h: 0.01
dt_control: 0.01
t_end: 8.0
controllers: {default: aec, 2: none}
events:
  - {t: 0.2, kind: bus_fault, bus: 2, r: 0.0, x: 0.05}
  - {t: 0.35, kind: fault_clear, bus: 2}
