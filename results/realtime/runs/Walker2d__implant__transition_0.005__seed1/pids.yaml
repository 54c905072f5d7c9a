perturbation: 842
planner: 843
recorder: 844
sim: 841
