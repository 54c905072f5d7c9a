perturbation: 11839
planner: 11840
recorder: 11841
sim: 11838
