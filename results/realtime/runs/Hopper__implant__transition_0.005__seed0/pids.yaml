perturbation: 11748
planner: 11749
recorder: 11750
sim: 11747
