perturbation: 1287
planner: 1288
recorder: 1289
sim: 1286
