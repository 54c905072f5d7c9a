perturbation: 14152
planner: 14153
recorder: 14154
sim: 14151
