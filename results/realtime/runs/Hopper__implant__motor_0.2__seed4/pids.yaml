perturbation: 31072
planner: 31073
recorder: 31074
sim: 31071
