#!/usr/bin/env bash
# Ships what scripts/train_experts.sh made for the named environments (issue #26, and #30 for Ant): each one's
# models and grid from $NEXT replace models/<env>/ and results/<env>/, and its cells in results/fresh (its check's
# Expert on 50 fresh seeds, its lane's other methods on 7000-7009); then results/all, results/fresh's tables,
# results/experts and the pinned returns are made anew from them, and each environment's cards table
# (models/<env>/cards.md, `implant-train cards`). What
# stays by hand afterwards: the README's headline, docs/results.md and the figures in models/README.md (the script
# prints the tables to start from), and `make test`.
#
#   scripts/adopt_next.sh HalfCheetah [Walker2d Hopper Ant]
#
# An environment is taken only when its lane went all the way: the expert in $NEXT/models/<env>/expert is the one a
# check in $NEXT/checks/ passed (Ant, with no paper's return to hold it to, needs a check too), and the grid's
# tables are there ($NEXT/results/<env>/summary.md, written after the sweep and the horizon study, and
# $NEXT/fresh/<env>/summary.md). Nothing is
# replaced unless every named environment is ready. MODELS and RESULTS (default models/ and results/) and
# PINS=0 (skip tests/data/lockstep_returns.py) are for trying it on copies.
set -euo pipefail
SELF=$(realpath "$0")
[ -n "${NEXT:-}" ] && NEXT=$(realpath -m "$NEXT")
[ -n "${MODELS:-}" ] && MODELS=$(realpath -m "$MODELS")
[ -n "${RESULTS:-}" ] && RESULTS=$(realpath -m "$RESULTS")
cd "$(dirname "$SELF")/.."
NEXT=${NEXT:-training_runs/next}
MODELS=${MODELS:-models}
RESULTS=${RESULTS:-results}
PYTHON=${IMPLANT_PYTHON:-.venv/bin/python}
EVAL=${IMPLANT_EVAL:-$(dirname "$PYTHON")/implant-eval}
PAPER="hopper halfcheetah walker2d"

[ $# -gt 0 ] || { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$SELF"; exit 2; }

folder_of() { echo "$1" | tr '[:upper:]' '[:lower:]'; }

# The check whose exported expert is the one the models were made from, and whether it passed: "<folder> <verdict>".
check_of() {  # folder
  local expert=$NEXT/models/$1/expert/bundle.json check
  for check in "$NEXT"/checks/*/; do
    cmp -s "$check/models/$1/expert/bundle.json" "$expert" || continue
    "$PYTHON" -c 'import json, sys; row = json.load(open(sys.argv[1]))[0]
print(sys.argv[2], {True: "pass", False: "fail"}.get(row.get("meets_target"), "none"))' "$check/experts.json" \
      "${check%/}"
    return 0
  done
  return 1
}

declare -a FOLDERS=() ENVS=() CHECKS=()
for env in "$@"; do
  folder=$(folder_of "$env")
  case " $PAPER ant " in *" $folder "*) ;; *) echo "adopt_next: $env is none of Hopper HalfCheetah Walker2d Ant" >&2; exit 2;; esac
  [ -e "$NEXT/models/$folder/expert/bundle.json" ] || { echo "adopt_next: $env: no expert in $NEXT/models/$folder (its lane has not reached the models)" >&2; exit 1; }
  found=$(check_of "$folder") || { echo "adopt_next: $env: no check in $NEXT/checks exported the expert of $NEXT/models/$folder" >&2; exit 1; }
  read -r check verdict <<< "$found"
  if [ "$verdict" = fail ]; then
    echo "adopt_next: $env: the expert misses 0.95 x the paper's return on fresh seeds ($check/experts.md); not shipped" >&2
    exit 1
  fi
  [ -e "$NEXT/results/$folder/summary.md" ] || { echo "adopt_next: $env: the grid is not done ($NEXT/results/$folder/summary.md missing)" >&2; exit 1; }
  if [ "$folder" != ant ] && [ ! -e "$NEXT/fresh/$folder/summary.md" ]; then
    echo "adopt_next: $env: the methods on fresh seeds are not done ($NEXT/fresh/$folder/summary.md missing)" >&2; exit 1
  fi
  echo "adopt_next: $env: expert checked in $(basename "$check") ($verdict), grid done"
  FOLDERS+=("$folder"); ENVS+=("$env"); CHECKS+=("$check")
done

for folder in "${FOLDERS[@]}"; do
  for kind in models results; do
    source=$NEXT/$kind/$folder
    target=$([ "$kind" = models ] && echo "$MODELS" || echo "$RESULTS")/$folder
    # A copy beside the target first, then swapped in: an interrupted adoption leaves the old files whole.
    mkdir -p "$(dirname "$target")" && rm -rf "$target.new" && cp -r "$source" "$target.new"
    rm -rf "$target" && mv "$target.new" "$target"
  done
  # Cards a pipeline wrote before evaluations clipped the action (2026-12-22) are evaluated again first.
  "$(dirname "$PYTHON")/implant-train" evaluate-cards "$MODELS/$folder" --no-progress
  "$(dirname "$PYTHON")/implant-train" cards "$MODELS/$folder" --out "$MODELS/$folder/cards.md"
  echo "adopt_next: $MODELS/$folder and $RESULTS/$folder replaced; the bundles' cards in $MODELS/$folder/cards.md"
done

if [[ " ${FOLDERS[*]} " =~ " "(hopper|halfcheetah|walker2d)" " ]]; then  # (Ant is in neither)
  # results/fresh: an adopted environment's cells are its check's (the Expert) and its lane's (every other method).
  mkdir -p "$RESULTS/fresh/cells"
  for i in "${!FOLDERS[@]}"; do
    [ "${FOLDERS[$i]}" = ant ] && continue
    find "$RESULTS/fresh/cells" -name "${ENVS[$i]}__*.json" -delete
    cp "${CHECKS[$i]}"/fresh/cells/*.json "$NEXT/fresh/${FOLDERS[$i]}"/cells/*.json "$RESULTS/fresh/cells/"
  done
  "$EVAL" tables --results "$RESULTS/fresh" --title "Every shipped policy on fresh evaluation seeds, clean"
  "$EVAL" experts --models "$MODELS" --fresh "$RESULTS/fresh" --out "$RESULTS/experts"
  paper=()
  for folder in $PAPER; do [ -d "$RESULTS/$folder/cells" ] && paper+=("$RESULTS/$folder"); done
  "$EVAL" tables --results "${paper[@]}" --out "$RESULTS/all"
  if [ "${PINS:-1}" != 0 ]; then
    "$PYTHON" tests/data/lockstep_returns.py
  fi
fi

for folder in "${FOLDERS[@]}"; do
  echo "== $folder: $RESULTS/$folder/summary.md"; sed -n '1,40p' "$RESULTS/$folder/summary.md"
done
echo "adopt_next: done. By hand: README's headline, docs/results.md, models/README.md's cards, then make test;" \
  "results/all mixes old and new experts until all three paper environments are adopted."
