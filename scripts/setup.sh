#!/usr/bin/env bash
# Set up (or bring up to date) the project's virtual environment: the one setup script, used by `make setup`,
# `make run`, CI and the Dockerfile.
#
#   scripts/setup.sh [full|runtime]
#
# runtime: what running the stack needs (requirements/runtime.txt; the nodes, the recorder, implant-run,
#          implant-bag); no torch, stable-baselines3 or Ray.
# full:    runtime plus training, evaluation, tests and development (requirements/full.txt). The default.
#
# The interpreter is $PYTHON, else the first of python3, python3.11, python3.12, python3.13 that is CPython
# 3.11-3.13 (the versions the ros-jazzy-* wheels are built for). Idempotent: each stage keeps a hash of its
# inputs in .venv/.stamps and reruns only when they changed (a changed pin reinstalls dependencies, a changed
# interface file rebuilds implant_msgs). Works with any pip from 23.0.1 (Debian 12's) on.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PROFILE=${1:-full}
VENV=${VENV:-$ROOT/.venv}
STAMPS=$VENV/.stamps
SUPPORTED="3.11 3.12 3.13"
case "$PROFILE" in
  full|runtime) ;;
  *) echo "setup: unknown profile '$PROFILE' (full or runtime)" >&2; exit 2 ;;
esac

# Hash of the named files that exist (names included, so adding or removing one changes it too).
stage_hash() { for f in "$@"; do if [ -f "$f" ]; then echo "$f"; cat "$f"; fi; done | sha256sum | cut -d' ' -f1; }
up_to_date() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
mark_done() { mkdir -p "$STAMPS"; echo "$2" > "$STAMPS/$1"; }
# Build tools are chatty (deprecation banners): keep their output in a log, show it when a stage fails.
quiet() { "$@" >> "$LOG" 2>&1 || { echo "setup: failed: $*" >&2; tail -n 60 "$LOG" >&2; exit 1; }; }
# "3.12" for a supported CPython, nothing (and status 1) otherwise.
supported_version() {
  local v
  v=$("$1" -c 'import sys, platform; print(platform.python_implementation(), "%d.%d" % sys.version_info[:2])' \
      2>/dev/null) || return 1
  case " $SUPPORTED " in *" ${v#CPython } "*) [ "${v%% *}" = CPython ] && echo "${v#CPython }" ;; *) return 1 ;; esac
}

if [ ! -x "$VENV/bin/python" ]; then
  if [ -n "${PYTHON:-}" ]; then
    version=$(supported_version "$PYTHON") \
      || { echo "setup: PYTHON=$PYTHON is not CPython $SUPPORTED (the ros-jazzy-* wheels are built for those)" >&2
           exit 1; }
  else
    for candidate in python3 python3.11 python3.12 python3.13; do
      if version=$(supported_version "$candidate"); then PYTHON=$candidate; break; fi
    done
    [ -n "${PYTHON:-}" ] \
      || { echo "setup: no CPython $SUPPORTED found (python3, python3.11..3.13); name one with PYTHON=..." >&2
           exit 1; }
  fi
  echo "setup: creating $VENV with $PYTHON (Python $version)"
  "$PYTHON" -m venv "$VENV"
elif [ -n "${PYTHON:-}" ]; then
  wanted=$(supported_version "$PYTHON") || { echo "setup: PYTHON=$PYTHON is not CPython $SUPPORTED" >&2; exit 1; }
  have=$(supported_version "$VENV/bin/python") || have=unknown
  [ "$wanted" = "$have" ] || { echo "setup: $VENV has Python $have, PYTHON=$PYTHON is $wanted: remove it" \
                                    "(make clean) or set VENV=... to a new folder" >&2; exit 1; }
fi
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check)
mkdir -p "$STAMPS"
LOG=$VENV/setup.log

# A full environment holds the runtime one: a runtime setup of a full .venv has nothing to do.
runtime_deps=$(stage_hash requirements/runtime.txt)
full_deps=$(stage_hash requirements/runtime.txt requirements/full.txt)
if [ "$PROFILE" = full ]; then
  if ! up_to_date deps-full "$full_deps"; then
    echo "setup: installing pinned dependencies (requirements/full.txt)"
    quiet "${PIP[@]}" install -r requirements/full.txt
    mark_done deps-full "$full_deps"
    mark_done deps-runtime "$runtime_deps"
  fi
elif ! up_to_date deps-runtime "$runtime_deps"; then
  echo "setup: installing pinned run-time dependencies (requirements/runtime.txt)"
  quiet "${PIP[@]}" install -r requirements/runtime.txt
  mark_done deps-runtime "$runtime_deps"
  rm -f "$STAMPS/deps-full"
fi

# implant_msgs depends on the interface files and on the ROS/build pins only, not on every dependency.
grep -E '^(ros-|catkin|scikit-build|setuptools)' requirements/runtime.txt > "$STAMPS/ros-pins"
msgs=$(stage_hash $(find implant_msgs -path implant_msgs/build -prune -o -type f -print | sort) "$STAMPS/ros-pins")
if ! up_to_date msgs "$msgs"; then
  echo "setup: building implant_msgs"
  # Built inside the venv, so that several venvs (Python versions) of one checkout never share a build folder.
  rm -rf "$VENV/.msgbuild" "$VENV/.msgwheel"
  quiet env AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV" "${PIP[@]}" wheel --no-build-isolation --no-deps \
    --config-settings build-dir="$VENV/.msgbuild" -w "$VENV/.msgwheel" ./implant_msgs
  quiet "${PIP[@]}" install --no-deps --force-reinstall "$VENV"/.msgwheel/implant_msgs-*.whl
  mark_done msgs "$msgs"
fi

RUNTIME_PACKAGES=(implant_core implant_ros implant_sim_node implant_planner_node implant_perturbation_node
                  implant_recording implant_bringup)
FULL_PACKAGES=("${RUNTIME_PACKAGES[@]}" training evaluation)
manifest_hash() { local files=(); for p in "$@"; do files+=("$p/pyproject.toml" "$p/setup.py" "$p/setup.cfg"); done
                  stage_hash "${files[@]}"; }
runtime_editable=$(manifest_hash "${RUNTIME_PACKAGES[@]}")
full_editable=$(manifest_hash "${FULL_PACKAGES[@]}")
if [ "$PROFILE" = full ]; then
  PACKAGES=("${FULL_PACKAGES[@]}"); up_to_date editable-full "$full_editable" && PACKAGES=()
else
  PACKAGES=("${RUNTIME_PACKAGES[@]}"); up_to_date editable-runtime "$runtime_editable" && PACKAGES=()
fi
if [ ${#PACKAGES[@]} -gt 0 ]; then
  echo "setup: installing the project's packages in editable mode"
  args=()
  for p in "${PACKAGES[@]}"; do args+=(-e "./$p"); done
  # Every package has a pyproject.toml, so any pip (23.0.1 included) builds a PEP 660 editable wheel whose
  # console scripts land in .venv/bin (a setup.py-only package would fall back to `setup.py develop`, which
  # honours the ROS packages' setup.cfg and puts them in .venv/lib/<pkg>). compat mode puts each project folder
  # on sys.path through a .pth file, so a package always wins over the same-named project folder that a run
  # from the repository root sees as a namespace package.
  quiet "${PIP[@]}" install --no-build-isolation --no-deps --config-settings editable_mode=compat "${args[@]}"
  mark_done editable-runtime "$runtime_editable"
  [ "$PROFILE" = full ] && mark_done editable-full "$full_editable"
fi
echo "setup: $VENV is up to date (source .venv/bin/activate)"
