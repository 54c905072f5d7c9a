perturbation: 32090
planner: 32091
recorder: 32092
sim: 32089
