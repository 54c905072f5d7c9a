#!/usr/bin/env bash
# Every model bundle of one environment, in the order the shipped ones were made:
# SAC expert -> export -> demonstrations -> BC x6 -> GAIL, GAIL-Expert-Noise, GAIL on both confounded observations.
#
#   scripts/train_env.sh Walker2d                      # the budgets used for models/ (hours on two cores)
#   EXPERT_STEPS=1500 EXPORT_CHECKPOINT=last GAIL_STEPS=6000 VARIANT_STEPS=3000 BC_STEPS=200 N_STEPS=1000 \
#     RUNS=/tmp/runs MODELS=/tmp/models scripts/train_env.sh Hopper    # a smoke run (about a minute)
#
# Every stage resumes or is skipped if its product exists, so an interrupted run is started again as is.
# Checkpoints go to $RUNS/<env>_<agent> (default runs/, ignored by git); bundles to $MODELS/<env> (default models/).
set -euo pipefail
ENV=${1:?usage: scripts/train_env.sh Hopper|HalfCheetah|Walker2d}
env=$(echo "$ENV" | tr '[:upper:]' '[:lower:]')
cd "$(dirname "$0")/.."
T=${IMPLANT_TRAIN:-.venv/bin/implant-train}
RUNS=${RUNS:-runs}
M=${MODELS:-models}/$env
EXPERT_STEPS=${EXPERT_STEPS:-1000000}
GAIL_STEPS=${GAIL_STEPS:-1000000}
VARIANT_STEPS=${VARIANT_STEPS:-500000}
BC_STEPS=${BC_STEPS:-20000}
# Table 5's batch (50000 for HalfCheetah and Walker2d) leaves 20 policy updates in 1M steps; Hopper keeps its 1024.
N_STEPS=${N_STEPS:-$([ "$ENV" = Hopper ] && echo 1024 || echo 5000)}
mkdir -p "$RUNS" "$M"
log() { echo "[$(date +%H:%M:%S)] $ENV: $*"; }
built() { [ -f "$1/bundle.json" ]; }

log "SAC expert ($EXPERT_STEPS steps; to stop it early once eval.csv looks good: pkill -f \"implant-train expert\")"
$T expert --env "$ENV" --steps "$EXPERT_STEPS" --threads 1 --out "$RUNS/${env}_expert_s0" || true
built "$M/expert" || $T export-expert --run "$RUNS/${env}_expert_s0" --out "$M/expert" --eval-episodes 10 \
  --checkpoint "${EXPORT_CHECKPOINT:-best}"
[ -f "$M/demos.npz" ] || $T demos --expert "$M/expert" --episodes 10 --seed 1000 --out "$M/demos.npz"
for nuisance in none action state; do
  suffix=""; [ "$nuisance" != none ] && suffix="_${nuisance}_nuisance"
  built "$M/bc$suffix" || $T bc --demos "$M/demos.npz" --nuisance $nuisance --out "$M/bc$suffix" --steps "$BC_STEPS"
  built "$M/bc_dropout$suffix" || $T bc --demos "$M/demos.npz" --nuisance $nuisance --dropout 0.2 \
    --out "$M/bc_dropout$suffix" --steps "$BC_STEPS"
done
gail() {  # agent, steps, extra flags
  local agent=$1 steps=$2; shift 2
  built "$M/$agent" || $T gail --demos "$M/demos.npz" --run "$RUNS/${env}_$agent" --out "$M/$agent" --seed 0 \
    --steps "$steps" --n-steps "$N_STEPS" "$@"
}
log GAIL; gail gail "$GAIL_STEPS"
log GAIL-Expert-Noise; gail gail_expert_noise "$VARIANT_STEPS" --expert-noise 0.05
log "GAIL, state nuisance"; gail gail_state_nuisance "$VARIANT_STEPS" --nuisance state
log "GAIL, action nuisance"; gail gail_action_nuisance "$VARIANT_STEPS" --nuisance action
for run in "$RUNS/${env}"_*; do $T plot "$run" > /dev/null; done
log "done: bundles in $M"
