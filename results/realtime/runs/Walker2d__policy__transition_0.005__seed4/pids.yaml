perturbation: 1467
planner: 1468
recorder: 1469
sim: 1466
