perturbation: 30015
planner: 30016
recorder: 30017
sim: 30014
