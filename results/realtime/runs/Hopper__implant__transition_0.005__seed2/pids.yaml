perturbation: 31645
planner: 31646
recorder: 31647
sim: 31644
