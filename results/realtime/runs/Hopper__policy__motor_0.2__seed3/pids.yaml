perturbation: 30890
planner: 30891
recorder: 30892
sim: 30889
