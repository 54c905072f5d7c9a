perturbation: 32446
planner: 32447
recorder: 32448
sim: 32445
