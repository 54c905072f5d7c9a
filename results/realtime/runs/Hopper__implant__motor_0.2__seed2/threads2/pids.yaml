perturbation: 2024
planner: 2025
recorder: 2026
sim: 2023
