perturbation: 753
planner: 754
recorder: 755
sim: 752
