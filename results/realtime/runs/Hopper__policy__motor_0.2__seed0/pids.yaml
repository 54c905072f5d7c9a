perturbation: 10424
planner: 10425
recorder: 10426
sim: 10423
