perturbation: 32713
planner: 32714
recorder: 32715
sim: 32712
