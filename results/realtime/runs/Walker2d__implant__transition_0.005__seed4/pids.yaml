perturbation: 1376
planner: 1377
recorder: 1378
sim: 1375
