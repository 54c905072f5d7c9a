perturbation: 11074
planner: 11075
recorder: 11076
sim: 11073
