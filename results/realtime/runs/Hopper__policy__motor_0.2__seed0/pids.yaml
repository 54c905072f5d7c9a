perturbation: 29855
planner: 29856
recorder: 29857
sim: 29854
