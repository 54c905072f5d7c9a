perturbation: 30739
planner: 30740
recorder: 30741
sim: 30738
