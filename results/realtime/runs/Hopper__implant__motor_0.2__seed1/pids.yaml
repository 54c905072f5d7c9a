perturbation: 14062
planner: 14063
recorder: 14064
sim: 14061
