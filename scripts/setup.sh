#!/usr/bin/env bash
# Set up (or bring up to date) the project's virtual environment: the one setup script, used by `make setup`,
# CI and the Dockerfile. Idempotent: each stage keeps a hash of its inputs in .venv/.stamps and reruns only
# when they changed (a changed pin reinstalls dependencies, a changed interface file rebuilds implant_msgs).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=${VENV:-$ROOT/.venv}
PYTHON=${PYTHON:-python3.11}
STAMPS=$VENV/.stamps

# Hash of the named files that exist (names included, so adding or removing one changes it too).
stage_hash() { for f in "$@"; do if [ -f "$f" ]; then echo "$f"; cat "$f"; fi; done | sha256sum | cut -d' ' -f1; }
up_to_date() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
mark_done() { mkdir -p "$STAMPS"; echo "$2" > "$STAMPS/$1"; }
# Build tools are chatty (deprecation banners): keep their output in a log, show it when a stage fails.
quiet() { "$@" >> "$LOG" 2>&1 || { echo "setup: failed: $*" >&2; tail -n 60 "$LOG" >&2; exit 1; }; }

if [ ! -x "$VENV/bin/python" ]; then
  command -v "$PYTHON" >/dev/null || PYTHON=python3
  "$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' \
    || { echo "setup: Python 3.11 is required (the ros-jazzy-* wheels are built for CPython 3.11)" >&2; exit 1; }
  echo "setup: creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check)
mkdir -p "$STAMPS"
LOG=$VENV/setup.log

deps=$(stage_hash constraints.txt)
if ! up_to_date deps "$deps"; then
  echo "setup: installing pinned dependencies (constraints.txt)"
  quiet "${PIP[@]}" install -r constraints.txt
  mark_done deps "$deps"
fi

# implant_msgs depends on the interface files and on the ROS/build pins only, not on every dependency.
grep -E '^(ros-|catkin|scikit-build|setuptools)' constraints.txt > "$STAMPS/ros-pins" 2>/dev/null || true
msgs=$(stage_hash $(find implant_msgs -path implant_msgs/build -prune -o -type f -print | sort) "$STAMPS/ros-pins")
if ! up_to_date msgs "$msgs"; then
  echo "setup: building implant_msgs"
  rm -rf implant_msgs/build "$VENV/.msgwheel"
  quiet env AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV" "${PIP[@]}" wheel --no-build-isolation --no-deps \
    -w "$VENV/.msgwheel" ./implant_msgs
  quiet "${PIP[@]}" install --no-deps --force-reinstall "$VENV"/.msgwheel/implant_msgs-*.whl
  mark_done msgs "$msgs"
fi

PACKAGES=(implant_core training evaluation implant_sim_node implant_planner_node implant_perturbation_node implant_ros)
manifests=()
for p in "${PACKAGES[@]}"; do manifests+=("$p/pyproject.toml" "$p/setup.py" "$p/setup.cfg"); done
editable=$(stage_hash "${manifests[@]}")
if ! up_to_date editable "$editable"; then
  echo "setup: installing the project's packages in editable mode"
  args=()
  for p in "${PACKAGES[@]}"; do args+=(-e "./$p"); done
  # compat mode puts each project folder on sys.path through a .pth file, so a package always wins over the
  # same-named project folder that a run from the repository root sees as a namespace package.
  quiet "${PIP[@]}" install --no-build-isolation --no-deps --config-settings editable_mode=compat "${args[@]}"
  mark_done editable "$editable"
fi
echo "setup: $VENV is up to date (source .venv/bin/activate)"
