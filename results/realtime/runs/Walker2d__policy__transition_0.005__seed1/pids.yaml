perturbation: 931
planner: 932
recorder: 933
sim: 930
