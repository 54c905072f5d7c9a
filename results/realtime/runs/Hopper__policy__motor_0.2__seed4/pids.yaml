perturbation: 14902
planner: 14903
recorder: 14904
sim: 14901
