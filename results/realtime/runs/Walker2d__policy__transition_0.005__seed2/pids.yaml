perturbation: 1109
planner: 1110
recorder: 1111
sim: 1108
