perturbation: 13717
planner: 13718
recorder: 13719
sim: 13716
