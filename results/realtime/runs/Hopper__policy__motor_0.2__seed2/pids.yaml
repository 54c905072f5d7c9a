perturbation: 14402
planner: 14403
recorder: 14404
sim: 14401
