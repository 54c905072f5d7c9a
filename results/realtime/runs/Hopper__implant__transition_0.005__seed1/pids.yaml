perturbation: 31467
planner: 31468
recorder: 31469
sim: 31466
