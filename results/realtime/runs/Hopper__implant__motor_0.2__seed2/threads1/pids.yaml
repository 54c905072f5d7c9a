perturbation: 1737
planner: 1738
recorder: 1739
sim: 1736
