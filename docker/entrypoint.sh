#!/usr/bin/env bash
# Start one node of the IMPLANT stack, or the whole stack, from the project's venv.
#   entrypoint.sh sim|planner|perturbation|recorder [--ros-args ...]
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
  stack                                     run the whole stack (implant-run options follow)
  bag                                       implant-bag info|report|play FILE
  train                                     implant-train SUBCOMMAND ...
  help                                      this text
USAGE
}

command=${1:-stack}
[ $# -gt 0 ] && shift
case "$command" in
  sim)          exec "$venv/bin/implant_sim_node" "$@" ;;
  planner)      exec "$venv/bin/implant_planner_node" "$@" ;;
  perturbation) exec "$venv/bin/implant_perturbation_node" "$@" ;;
  recorder)     exec "$venv/bin/implant_recorder" "$@" ;;
  stack)        exec "$venv/bin/implant-run" "$@" ;;
  bag)          exec "$venv/bin/implant-bag" "$@" ;;
  train)        exec "$venv/bin/implant-train" "$@" ;;
  help|-h|--help) usage ;;
  *) echo "entrypoint.sh: unknown command '$command'" >&2; usage >&2; exit 2 ;;
esac
