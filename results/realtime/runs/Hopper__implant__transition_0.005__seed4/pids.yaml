perturbation: 32001
planner: 32002
recorder: 32003
sim: 32000
