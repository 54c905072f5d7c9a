perturbation: 10716
planner: 10717
recorder: 10718
sim: 10715
