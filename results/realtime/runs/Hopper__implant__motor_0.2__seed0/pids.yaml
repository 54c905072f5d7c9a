perturbation: 29750
planner: 29751
recorder: 29752
sim: 29749
