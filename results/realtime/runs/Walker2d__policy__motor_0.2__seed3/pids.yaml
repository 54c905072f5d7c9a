perturbation: 381
planner: 382
recorder: 383
sim: 380
