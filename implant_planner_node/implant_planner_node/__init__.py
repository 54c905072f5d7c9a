"""IMPLANT planner node: decision-time planning and the baselines over implant_core."""
