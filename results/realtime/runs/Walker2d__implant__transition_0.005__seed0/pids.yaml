perturbation: 664
planner: 665
recorder: 666
sim: 663
