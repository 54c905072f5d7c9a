perturbation: 11586
planner: 11587
recorder: 11588
sim: 11585
