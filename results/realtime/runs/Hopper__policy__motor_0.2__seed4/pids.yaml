perturbation: 31177
planner: 31178
recorder: 31179
sim: 31176
