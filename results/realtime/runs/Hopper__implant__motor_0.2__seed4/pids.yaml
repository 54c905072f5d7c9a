perturbation: 14812
planner: 14813
recorder: 14814
sim: 14811
