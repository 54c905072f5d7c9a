perturbation: 11243
planner: 11244
recorder: 11245
sim: 11242
