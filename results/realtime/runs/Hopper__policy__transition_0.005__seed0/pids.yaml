perturbation: 31378
planner: 31379
recorder: 31380
sim: 31377
