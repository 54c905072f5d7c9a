# The two commands of the README: `make run` (the main job, with the launcher issue) and `make test`.
.PHONY: setup test lint bench clean

setup:
	@bash scripts/setup.sh

test: setup
	.venv/bin/ruff check .
	.venv/bin/python -m pytest

lint: setup
	.venv/bin/ruff check .

bench: setup
	.venv/bin/python bench/sim_step_overhead.py

clean:
	rm -rf .venv implant_msgs/build ros2_ws/build ros2_ws/install ros2_ws/log
