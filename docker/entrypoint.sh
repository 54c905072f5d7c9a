#!/usr/bin/env bash
# Start one node of the IMPLANT stack, or the whole stack, from the project's venv.
#   entrypoint.sh sim|planner|perturbation|recorder|bridge [--ros-args ...]
#   entrypoint.sh stack [implant-run options]     (the whole stack, then the report)
#   entrypoint.sh bag info|report|play FILE       (analysis of a recording)
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
venv=${IMPLANT_VENV:-$here/.venv}
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-42}

usage() {
  cat <<USAGE
usage: entrypoint.sh COMMAND [ARGS...]
  sim | planner | perturbation | recorder   start one node (ROS arguments follow)
  bridge                                    start the Foxglove bridge node (the live view, WebSocket)
  stack                                     run the whole stack (implant-run options follow)
  bag                                       implant-bag info|report|play FILE
  train | eval                              implant-train / implant-eval SUBCOMMAND ... (full image)
  help                                      this text
Each command answers --help.
USAGE
}

command=${1:-stack}
[ $# -gt 0 ] && shift
run() {  # the project's console script, or a clear word on why this image has none
  if [ ! -x "$venv/bin/$1" ]; then
    echo "entrypoint.sh: '$command' is not in this image ($venv/bin/$1 is missing): the runtime image has the" \
      "nodes, stack and bag; training and evaluation are in the full image" >&2
    exit 2
  fi
  exec "$venv/bin/$@"
}

case "$command" in
  sim)          run implant_sim_node "$@" ;;
  planner)      run implant_planner_node "$@" ;;
  perturbation) run implant_perturbation_node "$@" ;;
  recorder)     run implant_recorder "$@" ;;
  bridge)       run implant_foxglove_bridge "$@" ;;
  stack)        run implant-run "$@" ;;
  bag)          run implant-bag "$@" ;;
  train)        run implant-train "$@" ;;
  eval)         run implant-eval "$@" ;;
  help|-h|--help) usage ;;
  *) echo "entrypoint.sh: unknown command '$command'" >&2; usage >&2; exit 2 ;;
esac
