perturbation: 30413
planner: 30414
recorder: 30415
sim: 30412
