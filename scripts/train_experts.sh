#!/usr/bin/env bash
# The experts being trained for issues #26 (the paper's three at its level) and #30 (Ant), in two lanes of one CPU
# each (TQC in SBX, nice 19), each run until its evaluation reaches its target or 1M steps, then the lane's next:
#
#   lane 1: HalfCheetah to the paper's mean 9892, then Walker2d to 4585
#   lane 2: Ant to 4000 (rl-zoo's TQC / SAC at 1M steps: 3339 / 4616), then Hopper to 3570
#
#   scripts/train_experts.sh start     # both lanes in the background; a finished run is skipped, the others resume
#   scripts/train_experts.sh status    # each run's last and best evaluation, and whether it is training now
#   scripts/train_experts.sh pause     # SIGSTOP for a benchmark, a real-time measurement or CI; `resume` after it
#   scripts/train_experts.sh stop      # end the lanes and their runs (each resumes from its last checkpoint)
#   scripts/train_experts.sh keep      # copy what a run needs to resume (not its buffer) to training/checkpoints/
#
# Runs live in $RUNS (default training_runs/, ignored by git) with their replay buffers; on a fresh machine a run
# resumes from what `keep` put in $KEEP (default training/checkpoints/; it then refills its buffer first). Logs:
# $RUNS/<run>.log. STEPS (default 1000000) and EXPERT_ARGS (more `implant-train expert` options) make a smoke run:
#   RUNS=/tmp/runs KEEP=/tmp/kept STEPS=300 EXPERT_ARGS="--learning-starts 100 --eval-every 100 --eval-episodes 1" \
#     scripts/train_experts.sh lane Hopper:-1000 Walker2d:1e9     # one lane in the foreground
# The best actor of a finished run is checked over 50 fresh episodes by `implant-eval experts` after its export.
set -euo pipefail
SELF=$(realpath "$0")
# RUNS and KEEP given relative to where the script is called from; by default the repository's own folders.
[ -n "${RUNS:-}" ] && RUNS=$(realpath -m "$RUNS")
[ -n "${KEEP:-}" ] && KEEP=$(realpath -m "$KEEP")
cd "$(dirname "$SELF")/.."
RUNS=${RUNS:-training_runs}
KEEP=${KEEP:-training/checkpoints}
TRAIN=${IMPLANT_TRAIN:-.venv/bin/implant-train}
STEPS=${STEPS:-1000000}
read -r -a EXTRA <<< "${EXPERT_ARGS:-}"
LANE1="HalfCheetah:9892 Walker2d:4585"
LANE2="Ant:4000 Hopper:3570"
KEPT=(checkpoint.pt best_actor.pt eval.csv config.json)

run_name() { echo "$(echo "$1" | tr '[:upper:]' '[:lower:]')_expert_sbx_tqc"; }

train_one() {  # env target
  local name dir
  name=$(run_name "$1"); dir="$RUNS/$name"
  if [ ! -e "$dir/checkpoint.pt" ] && [ -e "$KEEP/$name/checkpoint.pt" ]; then
    mkdir -p "$dir"
    for f in "${KEPT[@]}"; do [ -e "$KEEP/$name/$f" ] && cp "$KEEP/$name/$f" "$dir/"; done
  fi
  mkdir -p "$RUNS"
  OMP_NUM_THREADS=1 nice -n 19 "$TRAIN" expert --env "$1" --algorithm sbx-tqc --steps "$STEPS" --threads 1 \
    --checkpoint-every 10000 --stop-at-return "$2" --out "$dir" "${EXTRA[@]}" >> "$dir.log" 2>&1
}

lane() {
  for item in "$@"; do train_one "${item%%:*}" "${item##*:}" || echo "$(date -Is) ${item%%:*} failed" >&2; done
}

# The runs of this script's lanes in $RUNS (by their --out, which ends the name or is followed by an option).
trainers() { pgrep -f -- "implant-train expert --env .* --out $RUNS/[a-z0-9]+_expert_sbx_tqc( |\$)" || true; }
trainer_of() { pgrep -f -- "implant-train expert --env $1 .*--out $RUNS/$(run_name "$1")( |\$)" | head -n 1 || true; }
lanes() { pgrep -f -- "train_experts.sh lane " || true; }

case "${1:-status}" in
  start)
    mkdir -p "$RUNS"
    if [ -n "$(trainers)$(lanes)" ]; then
      echo "experts are training already (pids $(trainers | xargs) $(lanes | xargs)): see status"; exit 1
    fi
    # shellcheck disable=SC2086
    nohup bash "$SELF" lane $LANE1 > "$RUNS/lane1.log" 2>&1 &
    # shellcheck disable=SC2086
    nohup bash "$SELF" lane $LANE2 > "$RUNS/lane2.log" 2>&1 &
    echo "lane 1 ($LANE1) and lane 2 ($LANE2) started; logs in $RUNS/" ;;
  lane) shift; lane "$@" ;;
  pause) for pid in $(trainers); do kill -STOP "$pid"; done; echo "paused: $(trainers | xargs)" ;;
  resume) for pid in $(trainers); do kill -CONT "$pid"; done; echo "resumed: $(trainers | xargs)" ;;
  stop)  # the lanes first, so that none starts its next run; a run loses what it did since its last checkpoint
    for pid in $(lanes); do kill "$pid"; done
    for pid in $(trainers); do kill -CONT "$pid"; kill "$pid"; done
    echo "stopped" ;;
  keep)
    for item in $LANE1 $LANE2; do
      name=$(run_name "${item%%:*}")
      [ -e "$RUNS/$name/checkpoint.pt" ] || continue
      mkdir -p "$KEEP/$name"
      for f in "${KEPT[@]}"; do [ -e "$RUNS/$name/$f" ] && cp "$RUNS/$name/$f" "$KEEP/$name/"; done
      echo "kept $name"
    done ;;
  status)
    for item in $LANE1 $LANE2; do
      name=$(run_name "${item%%:*}"); csv="$RUNS/$name/eval.csv"
      [ -e "$csv" ] || csv="$KEEP/$name/eval.csv"
      state="not started"
      # The run's own target (config.json), else the lane's.
      target=$(sed -n 's/.*"stop_at_return": *\([^,}]*\).*/\1/p' "$(dirname "$csv")/config.json" 2>/dev/null || true)
      [ -n "$target" ] && [ "$target" != null ] || target=${item##*:}
      if [ -e "$csv" ]; then
        state=$(awk -F, -v target="$target" 'NR > 1 { last = $1 ": " $2; if ($2 + 0 > best + 0 || NR == 2) best = $2 }
                END { printf "last %s, best %s of target %s", last, best, target }' "$csv")
      fi
      pid=$(trainer_of "${item%%:*}")
      status=""; [ -n "$pid" ] && status=" (training, pid $pid, $(ps -o stat= -p "$pid" | grep -q T && echo paused || echo running))"
      echo "$name: $state$status"
    done ;;
  *) echo "usage: $0 start|status|pause|resume|stop|keep" >&2; exit 2 ;;
esac
