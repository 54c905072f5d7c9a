perturbation: 14312
planner: 14313
recorder: 14314
sim: 14311
