perturbation: 30564
planner: 30565
recorder: 30566
sim: 30563
