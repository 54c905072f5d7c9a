perturbation: 1559
planner: 1560
recorder: 1561
sim: 1558
