perturbation: 31912
planner: 31913
recorder: 31914
sim: 31911
