perturbation: 30178
planner: 30179
recorder: 30180
sim: 30177
