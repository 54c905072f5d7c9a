perturbation: 32535
planner: 32536
recorder: 32537
sim: 32534
