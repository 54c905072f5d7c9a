perturbation: 1020
planner: 1021
recorder: 1022
sim: 1019
