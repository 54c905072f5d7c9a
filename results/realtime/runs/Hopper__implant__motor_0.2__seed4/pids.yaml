perturbation: 11495
planner: 11496
recorder: 11497
sim: 11494
