perturbation: 12000
planner: 12001
recorder: 12002
sim: 11999
