perturbation: 32624
planner: 32625
recorder: 32626
sim: 32623
