#!/usr/bin/env bash
# The experts being trained for issues #26 (the paper's three at its level) and #30 (Ant), and what follows each of
# them, in two lanes of one CPU each (nice 19). An item of a lane is an environment and the return its expert
# trains to (TQC in SBX, an evaluation every 10k steps, at most 1M steps); once it is there the lane goes on with
# the steps named in FOLLOW (default "check models grid"), then with its next item:
#
#   lane 1: HalfCheetah to the paper's mean 9892 (reached), then Walker2d to 4356
#   lane 2: Hopper to 3392, then Ant to 4000 (rl-zoo's TQC / SAC at 1M steps: 3339 / 4616; Hopper first since
#           2026-12-22: #26 needs all three paper experts, and Ant's run, at 310k steps, stood at 50-735)
#
#   check   the best actor exported and run on 50 fresh seeds (7000-7049; `implant-eval experts`: mean, worst
#           episode, falls, target 0.95 x the paper's; Ant, which has no paper's return, 0.95 x its lane's target:
#           its best five-episode evaluation, 4178 at 800k, was 2609 on the fresh seeds, falling in 35 of 50); an
#           expert that misses it trains on (to 1.03 x its best evaluation, again and again until it passes,
#           reaches 1M steps or trains no further); one that ends its steps without passing is checked at its
#           last step too, and the better of the two on the fresh seeds goes on
#   models  `implant-train pipeline` from that expert: demonstrations, BC, BC-Dropout, GAIL and its variants for
#           training runs 0, 1, 2 (Ant: demonstrations, BC, BC-Dropout, GAIL, run 0; #30)
#   grid    `implant-eval sweep` over them (every method and setting, evaluation seeds 0-4, the three runs; Ant:
#           Expert, BC, BC-Dropout, GAIL, GAIL-Reward-Only, IMPLANT clean and under motor noise 0.1 / 0.2, no
#           horizon study), the horizon study (H 0, 10, 50, 100 at B = 10, clean and motor 0.2, over the runs),
#           every method but the Expert clean on the fresh seeds of results/fresh (7000-7009, the runs;
#           $NEXT/fresh/<env>), and the tables
#
# Every step resumes where it stopped (runs from their checkpoints, the pipeline and the sweeps skip what they
# have), so `start` after a stop, a session's end or a fresh machine goes on where things were. Products go to
# $NEXT (default $RUNS/next): checks/<run>_at_<step>/, models/, runs/ (GAIL's checkpoints), results/<env>/, one log
# per environment; they replace models/ and results/ by hand, with the pinned returns, once every item is done.
#
#   scripts/train_experts.sh start     # both lanes in the background; what is done is skipped, the rest resumes
#   scripts/train_experts.sh status    # each run's last and best evaluation, its checks, models and cells
#   scripts/train_experts.sh pause     # SIGSTOP to the lanes and all under them, for a benchmark, a real-time
#                                      # measurement or CI; `resume` after it
#   scripts/train_experts.sh stop      # end the lanes and their jobs (each resumes from its last checkpoint)
#   scripts/train_experts.sh keep      # copy what the runs need to resume (not their buffers) and $NEXT's
#                                      # products (not GAIL's checkpoints) to training/checkpoints/; restored by
#                                      # `start` where there is no run there (no $NEXT) yet
#
# `start` also keeps every KEEP_EVERY seconds (default 1800; 0: never) while a lane runs and is not paused, and
# once more when the lanes end: a session cut off without warning leaves at most that much training uncopied (the
# copies are in the working tree, to be committed).
#
# Runs live in $RUNS (default training_runs/, ignored by git) with their replay buffers; on a fresh machine a run
# resumes from what `keep` put in $KEEP (default training/checkpoints/; it then refills its buffer first). Logs:
# $RUNS/<run>.log. STEPS (default 1000000) and EXPERT_ARGS (more `implant-train expert` options) make a smoke run;
# CHECK_SEEDS, TRAINING_SEEDS, FRESH_SEEDS, PIPELINE_ARGS, SWEEP_ARGS, ABLATION_ARGS and FRESH_ARGS (appended to
# their commands, so they override the defaults) likewise:
#   RUNS=/tmp/runs KEEP=/tmp/kept STEPS=300 EXPERT_ARGS="--learning-starts 100 --eval-every 100 --eval-episodes 1" \
#     FOLLOW=none scripts/train_experts.sh lane Hopper:-1000 Walker2d:1e9     # one lane in the foreground
set -euo pipefail
SELF=$(realpath "$0")
# RUNS, KEEP and NEXT given relative to where the script is called from; by default the repository's own folders.
[ -n "${RUNS:-}" ] && RUNS=$(realpath -m "$RUNS")
[ -n "${KEEP:-}" ] && KEEP=$(realpath -m "$KEEP")
[ -n "${NEXT:-}" ] && NEXT=$(realpath -m "$NEXT")
cd "$(dirname "$SELF")/.."
RUNS=${RUNS:-training_runs}
KEEP=${KEEP:-training/checkpoints}
NEXT=${NEXT:-$RUNS/next}
TRAIN=${IMPLANT_TRAIN:-.venv/bin/implant-train}
EVAL=${IMPLANT_EVAL:-$(dirname "$TRAIN")/implant-eval}
PYTHON=${IMPLANT_PYTHON:-$(dirname "$TRAIN")/python}
STEPS=${STEPS:-1000000}
KEEP_EVERY=${KEEP_EVERY:-1800}
FOLLOW=${FOLLOW:-check models grid}
read -r -a EXTRA <<< "${EXPERT_ARGS:-}"
read -r -a CHECK_SEED_LIST <<< "${CHECK_SEEDS:-$(seq -s ' ' 7000 7049)}"
read -r -a TRAINING_SEED_LIST <<< "${TRAINING_SEEDS:-0 1 2}"
read -r -a PIPELINE_EXTRA <<< "${PIPELINE_ARGS:-}"
read -r -a SWEEP_EXTRA <<< "${SWEEP_ARGS:-}"
read -r -a ABLATION_EXTRA <<< "${ABLATION_ARGS:-}"
read -r -a FRESH_SEED_LIST <<< "${FRESH_SEEDS:-$(seq -s ' ' 7000 7009)}"
read -r -a FRESH_EXTRA <<< "${FRESH_ARGS:-}"
# Walker2d's and Hopper's targets are the check's, 0.95 x the paper's mean (since 2026-12-22): a five-episode
# evaluation that reaches it is only a candidate, and the 50-seed check decides (a miss trains on); the paper's
# mean itself cost Hopper hours of a run swinging between 1200 and 3400.
LANE1="HalfCheetah:9892 Walker2d:4356"
LANE2="Hopper:3392 Ant:4000"
KEPT=(checkpoint.pt best_actor.pt eval.csv config.json)

run_name() { echo "$(folder_of "$1")_expert_sbx_tqc"; }
folder_of() { echo "$1" | tr '[:upper:]' '[:lower:]'; }  # models/<folder>/, results/<folder>/
follows() { [[ " $FOLLOW " == *" $1 "* ]]; }
quietly() { OMP_NUM_THREADS=1 nice -n 19 "$@"; }

train_one() {  # env target
  local name dir
  name=$(run_name "$1"); dir="$RUNS/$name"
  if [ ! -e "$dir/checkpoint.pt" ] && [ -e "$KEEP/$name/checkpoint.pt" ]; then  # (the checkpoint last: it says done)
    mkdir -p "$dir"
    for f in "${KEPT[@]}"; do
      [ "$f" = checkpoint.pt ] || [ ! -e "$KEEP/$name/$f" ] || cp "$KEEP/$name/$f" "$dir/" || return 1
    done
    cp "$KEEP/$name/checkpoint.pt" "$dir/checkpoint.pt.tmp" && mv "$dir/checkpoint.pt.tmp" "$dir/checkpoint.pt" || return 1
  fi
  mkdir -p "$RUNS"
  quietly "$TRAIN" expert --env "$1" --algorithm sbx-tqc --steps "$STEPS" --threads 1 \
    --checkpoint-every 10000 --stop-at-return "$2" --out "$dir" "${EXTRA[@]}" >> "$dir.log" 2>&1
}

# One number of a run, read with the project's own Python: best_step, steps (trained so far), best_return.
run_fact() {  # fact run-directory
  "$PYTHON" - "$1" "$2" <<'PY'
import csv, sys
from pathlib import Path
import torch
fact, run = sys.argv[1], Path(sys.argv[2])
if fact == "best_step":
    print(int(torch.load(run / "best_actor.pt", weights_only=True)["step"]))
elif fact == "steps":
    print(int(torch.load(run / "checkpoint.pt", weights_only=True)["num_timesteps"]))
else:
    print(max(float(r["return_mean"]) for r in csv.DictReader((run / "eval.csv").open())))
PY
}

# pass or fail for the check in $1: against 0.95 x the paper's return, or where there is none (Ant) 0.95 x the
# lane's target $2.
verdict() {
  "$PYTHON" -c 'import json, sys; row = json.load(open(sys.argv[1]))[0]
met = row.get("meets_target")
met = row["fresh_mean"] >= 0.95 * float(sys.argv[2]) if met is None else met
print("pass" if met else "fail")' "$1/experts.json" "$2"
}

fresh_mean() { "$PYTHON" -c 'import json, sys; print(json.load(open(sys.argv[1]))[0]["fresh_mean"])' "$1/experts.json"; }

check_one() {  # env [best|last] -> prints the check's folder: that actor, exported, on the fresh seeds
  local env=$1 which=${2:-best} name dir check folder step
  name=$(run_name "$env"); dir="$RUNS/$name"; folder=$(folder_of "$env")
  step=$(run_fact "$([ "$which" = best ] && echo best_step || echo steps)" "$dir") || return 1
  check="$NEXT/checks/${name}_at_$step"  # (the best actor of a step is the last one of that step)
  if [ ! -e "$check/experts.json" ]; then
    rm -rf "$check/models"
    quietly "$TRAIN" export-expert --run "$dir" --checkpoint "$which" --out "$check/models/$folder/expert" \
      --eval-episodes 10 >&2 &&
      quietly "$EVAL" sweep --envs "$env" --methods Expert --settings clean --seeds "${CHECK_SEED_LIST[@]}" \
        --models "$check/models" --results "$check/fresh" --num-cpus 1 >&2 &&
      quietly "$EVAL" experts --models "$check/models" --fresh "$check/fresh" --out "$check" >&2 || return 1
  fi
  echo "$check"
}

expert_one() {  # env target -> prints the passed check's folder, else the better of the best's and the last's
  local env=$1 target=$2 goal=$2 name dir check last result steps best before=-1
  name=$(run_name "$env"); dir="$RUNS/$name"
  while :; do
    # (Lanes run their items in an `||` list, where bash's errexit is off: every failure is returned by hand.)
    train_one "$env" "$target" || return 1
    follows check || return 0
    check=$(check_one "$env") && result=$(verdict "$check" "$goal") && steps=$(run_fact steps "$dir") || return 1
    echo "$(date -Is) $env: check of $(basename "$check"): $result" >&2
    if [ "$result" = fail ] && { [ "$steps" -ge "$STEPS" ] || [ "$steps" = "$before" ]; }; then
      # Trained out: a lucky five-episode evaluation can have made the best actor; the last may hold up better.
      last=$(check_one "$env" last) || return 1
      if [ "$last" != "$check" ]; then
        echo "$(date -Is) $env: check of $(basename "$last") (the last actor): $(verdict "$last" "$goal")" >&2
        if "$PYTHON" -c 'import sys; sys.exit(not float(sys.argv[1]) > float(sys.argv[2]))' \
            "$(fresh_mean "$last")" "$(fresh_mean "$check")"; then check=$last; fi
        echo "$(date -Is) $env: $(basename "$check") goes on (the higher mean on the fresh seeds)" >&2
      fi
      break
    fi
    if [ "$result" = pass ]; then break; fi
    before=$steps
    # On past the best evaluation so far, so that a new best actor is exported and checked.
    best=$(run_fact best_return "$dir") || return 1
    target=$(awk -v best="$best" 'BEGIN { up = 0.03 * (best < 0 ? -best : best); printf "%.1f", best + (up > 1 ? up : 1) }')
    echo "$(date -Is) $env: the expert misses the target on fresh seeds: training on to $target" >&2
  done
  echo "$check"
}

models_one() {  # env check-folder
  local env=$1 folder seeds stages
  folder=$(folder_of "$env")
  if [ ! -e "$NEXT/models/$folder/expert/bundle.json" ]; then
    rm -rf "$NEXT/models/$folder/expert.tmp"
    mkdir -p "$NEXT/models/$folder" && cp -r "$2/models/$folder/expert" "$NEXT/models/$folder/expert.tmp" &&
      rm -rf "$NEXT/models/$folder/expert" && mv "$NEXT/models/$folder/expert.tmp" "$NEXT/models/$folder/expert" ||
      return 1
  elif ! cmp -s "$2/models/$folder/expert/bundle.json" "$NEXT/models/$folder/expert/bundle.json"; then
    # Demonstrations, BC and GAIL made from another expert would be taken for this one's.
    echo "$(date -Is) $env: $NEXT/models/$folder was made from another expert than $(basename "$2")'s;" \
      "move it away to make the models from this one" >&2
    return 1
  fi
  if [ "$env" = Ant ]; then seeds=(0); stages=(demos bc gail)
  else seeds=("${TRAINING_SEED_LIST[@]}"); stages=(demos bc gail variants); fi
  quietly "$TRAIN" pipeline --env "$env" --seeds "${seeds[@]}" --stages "${stages[@]}" --models "$NEXT/models" \
    --runs "$NEXT/runs" --num-cpus 1 --gail-envs 8 --no-progress "${PIPELINE_EXTRA[@]}"
}

grid_one() {  # env
  local env=$1 results fresh
  results="$NEXT/results/$(folder_of "$env")"; fresh="$NEXT/fresh/$(folder_of "$env")"
  if [ "$env" = Ant ]; then
    quietly "$EVAL" sweep --envs Ant --methods Expert BC BC-Dropout GAIL GAIL-Reward-Only IMPLANT \
      --settings clean "motor 0.1" "motor 0.2" \
      --seeds 0 1 2 3 4 --models "$NEXT/models" --results "$results" --num-cpus 1 "${SWEEP_EXTRA[@]}" || return 1
  else
    quietly "$EVAL" sweep --envs "$env" --seeds 0 1 2 3 4 --training-seeds "${TRAINING_SEED_LIST[@]}" \
      --models "$NEXT/models" --results "$results" --num-cpus 1 "${SWEEP_EXTRA[@]}" || return 1
    quietly "$EVAL" ablation --env "$env" --horizons 0 10 50 100 --budget 10 --settings clean "motor 0.2" \
      --seeds 0 1 2 3 4 --training-seeds "${TRAINING_SEED_LIST[@]}" --models "$NEXT/models" \
      --results "$results" --num-cpus 1 "${ABLATION_EXTRA[@]}" || return 1
    # The methods on the seeds of results/fresh too (the Expert's are its check's), which adopt_next.sh replaces.
    quietly "$EVAL" sweep --envs "$env" --methods BC BC-Dropout GAIL GAIL-Reward-Only GAIL-Expert-Noise IMPLANT \
      --settings clean --seeds "${FRESH_SEED_LIST[@]}" --training-seeds "${TRAINING_SEED_LIST[@]}" \
      --models "$NEXT/models" --results "$fresh" --num-cpus 1 "${FRESH_EXTRA[@]}" &&
      quietly "$EVAL" tables --results "$fresh" --title "$env on fresh seeds (new experts)" ||
      return 1
  fi
  quietly "$EVAL" tables --results "$results" --title "IMPLANT on this stack: $env (new experts)"
}

item() {  # env target: the expert, then what FOLLOW names
  local env=$1 log check
  follows check || { expert_one "$env" "$2"; return; }
  log="$NEXT/$(folder_of "$env").log"
  mkdir -p "$NEXT"
  check=$(expert_one "$env" "$2" 2>> "$log") || return 1
  follows models && [ -n "$check" ] || return 0
  models_one "$env" "$check" >> "$log" 2>&1 || return 1
  follows grid || return 0
  grid_one "$env" >> "$log" 2>&1
}

lane() {
  for entry in "$@"; do item "${entry%%:*}" "${entry##*:}" || echo "$(date -Is) ${entry%%:*} failed" >&2; done
}

keeper() {  # seconds: `keep` that often while a lane runs (not while paused: nothing changes), then once more
  local waited=0
  while [ -n "$(lanes)" ]; do
    sleep 1; waited=$((waited + 1))
    # shellcheck disable=SC2046
    if [ "$waited" -ge "$1" ] && [ -n "$(running $(lanes))" ]; then
      echo "$(date -Is) keep"; bash "$SELF" keep || true; waited=0
    fi
  done
  echo "$(date -Is) the lanes have ended: keep"; bash "$SELF" keep
}

# The processes of the lanes: the lanes `start` began (their pids in $RUNS/lanes.pid) and every process under
# them (the expert runs, the pipelines and sweeps, Ray's processes under those); besides, any expert run in $RUNS
# or job writing into $NEXT started by hand (by their options: --out, --models, --results, --runs).
lanes() {
  [ -e "$RUNS/lanes.pid" ] || return 0
  for pid in $(cat "$RUNS/lanes.pid"); do
    tr '\0' ' ' 2> /dev/null < "/proc/$pid/cmdline" | grep -q "train_experts.sh lane " && echo "$pid"
  done
  return 0
}
trainers() { pgrep -f -- "implant-train expert --env .* --out $RUNS/[a-z0-9]+_expert_sbx_tqc( |\$)" || true; }
trainer_of() { pgrep -f -- "implant-train expert --env $1 .*--out $RUNS/$(run_name "$1")( |\$)" | head -n 1 || true; }
followers() { pgrep -f -- "implant-(train|eval) [a-z-]+ .*--(out|models|results|runs) $NEXT/" || true; }
with_children() {
  for pid in "$@"; do
    echo "$pid"
    for child in $(pgrep -P "$pid" || true); do with_children "$child"; done
  done
}
everything() { with_children $(lanes) $(trainers) $(followers) | sort -un; }
running() { for pid in "$@"; do ps -o stat= -p "$pid" 2> /dev/null | grep -qv '^T' && echo "$pid"; done; return 0; }
alive() { for pid in "$@"; do kill -0 "$pid" 2> /dev/null && echo "$pid"; done; return 0; }

# The commands, read whole before any runs: a lane runs for hours, and bash would read on in a script edited
# meanwhile from where it was.
main() {
  case "${1:-status}" in
    start)
      mkdir -p "$RUNS"
      if [ -n "$(everything)" ]; then
        echo "experts are training already (pids $(everything | xargs)): see status"; exit 1
      fi
      if [ ! -e "$NEXT" ] && [ -e "$KEEP/next" ]; then  # through a temporary copy: a whole one or none
        rm -rf "$NEXT.tmp"; mkdir -p "$(dirname "$NEXT")"; cp -r "$KEEP/next" "$NEXT.tmp"; mv "$NEXT.tmp" "$NEXT"
      fi
      # shellcheck disable=SC2086
      nohup bash "$SELF" lane $LANE1 > "$RUNS/lane1.log" 2>&1 &
      echo $! > "$RUNS/lanes.pid"
      # shellcheck disable=SC2086
      nohup bash "$SELF" lane $LANE2 > "$RUNS/lane2.log" 2>&1 &
      echo $! >> "$RUNS/lanes.pid"
      echo "lane 1 ($LANE1) and lane 2 ($LANE2) started; logs in $RUNS/ and $NEXT/"
      if [ "$KEEP_EVERY" != 0 ]; then
        nohup bash "$SELF" keeper "$KEEP_EVERY" >> "$RUNS/keeper.log" 2>&1 &
        echo "what they need to resume is kept in $KEEP every $KEEP_EVERY s ($RUNS/keeper.log)"
      fi ;;
    lane) shift; lane "$@" ;;
    keeper) keeper "$2" ;;
    # The lanes too: a lane between two jobs would otherwise start the next one unpaused.
    # shellcheck disable=SC2046
    pause) pids=$(everything | xargs); [ -z "$pids" ] || kill -STOP $pids 2> /dev/null || true; echo "paused: $pids" ;;
    # shellcheck disable=SC2046
    resume) pids=$(everything | xargs); [ -z "$pids" ] || kill -CONT $pids 2> /dev/null || true; echo "resumed: $pids" ;;
    stop)  # every process at once (a lane stopped first would start its next job); each job resumes from its
      # last checkpoint. Processes that ended meanwhile (Ray's, as its driver shuts down) are not an error.
      pids=$(everything | xargs)
      if [ -n "$pids" ]; then
        # shellcheck disable=SC2086
        { kill -TERM $pids; kill -CONT $pids; } 2> /dev/null || true
        for _ in $(seq 1 60); do
          # shellcheck disable=SC2086
          [ -n "$(alive $pids)" ] || break; sleep 1
        done
      fi
      rm -f "$RUNS/lanes.pid"
      echo "stopped" ;;
    keep)  # (the lanes paused meanwhile, so that nothing changes under the copy; those paused already stay so)
      mkdir -p "$RUNS"; exec 9> "$RUNS/keep.lock"; flock 9  # one keep at a time: the keeper's and one by hand
      # shellcheck disable=SC2046
      pids=$(running $(everything) | xargs)
      # shellcheck disable=SC2086
      [ -z "$pids" ] || kill -STOP $pids 2> /dev/null || true
      # shellcheck disable=SC2086
      trap '[ -z "$pids" ] || kill -CONT $pids 2> /dev/null || true' EXIT
      for entry in $LANE1 $LANE2; do
        name=$(run_name "${entry%%:*}")
        [ -e "$RUNS/$name/checkpoint.pt" ] || continue
        mkdir -p "$KEEP/$name"
        for f in "${KEPT[@]}"; do [ -e "$RUNS/$name/$f" ] && cp "$RUNS/$name/$f" "$KEEP/$name/"; done
        echo "kept $name"
      done
      # The products, without GAIL's checkpoints (a GAIL job without them starts again) and empty logs: a copy
      # of what $NEXT holds now, so that a product removed there (made from bad inputs) is not restored.
      products=$(cd "$NEXT" 2> /dev/null && find . -path ./runs -prune -o -type f ! -empty -print -quit || true)
      if [ -n "$products" ]; then
        rm -rf "$KEEP/next.tmp" && mkdir -p "$KEEP/next.tmp"
        (cd "$NEXT" && find . -path ./runs -prune -o -type f ! -empty -print0 | tar --null -T - -cf -) |
          tar -C "$KEEP/next.tmp" -xf -
        rm -rf "$KEEP/next" && mv "$KEEP/next.tmp" "$KEEP/next"
        echo "kept $NEXT's products in $KEEP/next"
      fi ;;
    status)
      for entry in $LANE1 $LANE2; do
        env=${entry%%:*}; name=$(run_name "$env"); csv="$RUNS/$name/eval.csv"; folder=$(folder_of "$env")
        [ -e "$csv" ] || csv="$KEEP/$name/eval.csv"
        state="not started"
        # The run's own target (config.json), else the lane's.
        target=$(sed -n 's/.*"stop_at_return": *\([^,}]*\).*/\1/p' "$(dirname "$csv")/config.json" 2>/dev/null || true)
        [ -n "$target" ] && [ "$target" != null ] || target=${entry##*:}
        if [ -e "$csv" ]; then
          state=$(awk -F, -v target="$target" 'NR > 1 { last = $1 ": " $2; if ($2 + 0 > best + 0 || NR == 2) best = $2 }
                  END { printf "last %s, best %s of target %s", last, best, target }' "$csv")
        fi
        pid=$(trainer_of "$env")
        status=""; [ -n "$pid" ] && status=" (training, pid $pid, $(ps -o stat= -p "$pid" | grep -q T && echo paused || echo running))"
        echo "$name: $state$status"
        for check in "$NEXT/checks/${name}_at_"*/experts.json; do
          [ -e "$check" ] || continue
          "$PYTHON" - "$check" "$(basename "$(dirname "$check")")" "${entry##*:}" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))[0]
line = (f"  check {sys.argv[2]}: {len(r.get('fresh_returns', []))} fresh episodes, mean {r['fresh_mean']:.0f}, "
        f"worst {r['fresh_min']:.0f}, {r.get('fresh_falls', '?')} falls")
if r.get("target"):
    line += f", target {r['target']:.0f}: {'met' if r.get('meets_target') else 'missed'}"
else:  # no paper return (Ant): held to 0.95 x the lane's target, as verdict() does
    goal = 0.95 * float(sys.argv[3])
    line += f", target {goal:.0f} (0.95 x the lane's): {'met' if r['fresh_mean'] >= goal else 'missed'}"
print(line)
PY
        done
        bundles=$( (find "$NEXT/models/$folder" -name bundle.json 2> /dev/null || true) | wc -l)
        cells=$( (find "$NEXT/results/$folder/cells" -name '*.json' 2> /dev/null || true) | wc -l)
        horizon=$( (find "$NEXT/results/$folder/cells" -name '*__H[0-9]*.json' 2> /dev/null || true) | wc -l)
        fresh=$( (find "$NEXT/fresh/$folder/cells" -name '*.json' 2> /dev/null || true) | wc -l)
        [ "$bundles$cells" = 00 ] || echo "  $NEXT/models/$folder: $bundles bundles; $NEXT/results/$folder: $cells cells" \
          "($horizon of them the horizon study's); $NEXT/fresh/$folder: $fresh cells"
      done
      keeper=$(pgrep -f -- "train_experts.sh keeper " | head -n 1 || true)
      last=$(grep -E '^[0-9T:+-]+ keep$' "$RUNS/keeper.log" 2> /dev/null | tail -n 1 | cut -d' ' -f1 || true)
      if [ -n "$keeper" ]; then echo "keeper: pid $keeper, last keep ${last:-none yet} (into $KEEP)"
      elif [ -n "$(lanes)" ]; then echo "keeper: none (keep by hand: $0 keep)"; fi ;;
    *) echo "usage: $0 start|status|pause|resume|stop|keep|keeper SECONDS" >&2; exit 2 ;;
  esac
}

main "$@"; exit $?
