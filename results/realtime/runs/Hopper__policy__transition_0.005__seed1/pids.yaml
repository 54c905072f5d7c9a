perturbation: 31556
planner: 31557
recorder: 31558
sim: 31555
