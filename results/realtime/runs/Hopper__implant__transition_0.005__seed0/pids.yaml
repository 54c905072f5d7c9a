perturbation: 31281
planner: 31282
recorder: 31283
sim: 31280
