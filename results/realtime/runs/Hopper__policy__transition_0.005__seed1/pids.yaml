perturbation: 15402
planner: 15403
recorder: 15404
sim: 15401
