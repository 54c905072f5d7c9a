perturbation: 32357
planner: 32358
recorder: 32359
sim: 32356
