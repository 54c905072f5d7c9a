perturbation: 31823
planner: 31824
recorder: 31825
sim: 31822
