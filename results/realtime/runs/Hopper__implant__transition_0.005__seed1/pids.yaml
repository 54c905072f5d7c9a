perturbation: 15312
planner: 15313
recorder: 15314
sim: 15311
