perturbation: 10593
planner: 10594
recorder: 10595
sim: 10592
