perturbation: 15062
planner: 15063
recorder: 15064
sim: 15061
