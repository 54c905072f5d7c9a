perturbation: 1198
planner: 1199
recorder: 1200
sim: 1197
