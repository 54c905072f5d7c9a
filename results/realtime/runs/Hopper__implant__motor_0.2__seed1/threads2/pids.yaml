perturbation: 1934
planner: 1935
recorder: 1936
sim: 1933
