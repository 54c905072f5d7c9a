perturbation: 10983
planner: 10984
recorder: 10985
sim: 10982
