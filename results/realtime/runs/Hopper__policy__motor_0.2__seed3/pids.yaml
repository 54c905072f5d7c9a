perturbation: 11334
planner: 11335
recorder: 11336
sim: 11333
