perturbation: 31734
planner: 31735
recorder: 31736
sim: 31733
