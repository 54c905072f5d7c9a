perturbation: 470
planner: 471
recorder: 472
sim: 469
