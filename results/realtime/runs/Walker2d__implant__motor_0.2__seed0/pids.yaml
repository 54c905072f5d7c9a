perturbation: 32179
planner: 32180
recorder: 32181
sim: 32178
