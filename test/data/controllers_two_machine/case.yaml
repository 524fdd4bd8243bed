name: controllers_two_machine
base_mva: 100.0
source: "aec_node test case (test/test_controllers_spm.py): machine 1 on a lossy line to a load bus, a second line to a stiff 5000 MVA machine"
