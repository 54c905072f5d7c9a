perturbation: 1826
planner: 1827
recorder: 1828
sim: 1825
