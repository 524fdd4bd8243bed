name: smib
base_mva: 100.0
source: "spm_sim test case: one machine (bus 1) feeding a stiff bus (bus 3, a machine with huge H) through two parallel lines via bus 2, which has a small load"
