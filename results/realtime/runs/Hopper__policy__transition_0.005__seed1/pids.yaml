perturbation: 12100
planner: 12101
recorder: 12102
sim: 12099
