perturbation: 32268
planner: 32269
recorder: 32270
sim: 32267
