perturbation: 14652
planner: 14653
recorder: 14654
sim: 14651
