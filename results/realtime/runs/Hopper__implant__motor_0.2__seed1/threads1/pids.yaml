perturbation: 1648
planner: 1649
recorder: 1650
sim: 1647
