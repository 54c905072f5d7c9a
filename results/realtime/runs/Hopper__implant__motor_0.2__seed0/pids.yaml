perturbation: 10333
planner: 10334
recorder: 10335
sim: 10332
