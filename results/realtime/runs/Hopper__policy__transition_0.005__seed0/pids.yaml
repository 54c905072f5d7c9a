perturbation: 15152
planner: 15153
recorder: 15154
sim: 15151
