perturbation: 13837
planner: 13838
recorder: 13839
sim: 13836
