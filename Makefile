# The two commands of the README: `make run` (the main job, with the launcher issue) and `make test`.
.PHONY: setup setup-runtime run test lint bench clean

# Everything: training, evaluation, tests (requirements/full.txt). PYTHON=python3.12 picks the interpreter.
setup:
	@bash scripts/setup.sh full

# Only what running the stack needs (requirements/runtime.txt): no torch, stable-baselines3 or Ray.
setup-runtime:
	@bash scripts/setup.sh runtime

# The main job: Hopper, the shipped IMPLANT bundle, lockstep, motor noise 0.1, one full episode, recorded to
# runs/<timestamp>/run.mcap, then the report. Options: make run ARGS="--env Hopper --method policy ...".
run: setup-runtime
	.venv/bin/implant-run $(ARGS)

test: setup
	.venv/bin/ruff check .
	.venv/bin/python -m pytest

lint: setup
	.venv/bin/ruff check .

bench: setup
	.venv/bin/python bench/planner_bench.py
	.venv/bin/python bench/sim_step_overhead.py
	.venv/bin/python bench/recorder_throughput.py

clean:
	rm -rf .venv implant_msgs/build ros2_ws/build ros2_ws/install ros2_ws/log
