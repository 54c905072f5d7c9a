perturbation: 559
planner: 560
recorder: 561
sim: 558
