perturbation: 14562
planner: 14563
recorder: 14564
sim: 14561
