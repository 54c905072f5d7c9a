#!/usr/bin/env bash
# Every model bundle of one environment, as the shipped ones were made (expert -> export -> demonstrations -> BC x6
# -> GAIL, GAIL-Expert-Noise, GAIL on both confounded observations): `implant-train pipeline`, as Ray tasks on this
# machine's cores (RAY_ADDRESS: on a cluster), for the training seeds in SEEDS (default 0).
#
#   scripts/train_env.sh Walker2d                      # the budgets used for models/ (hours on two cores)
#   EXPERT_STEPS=1500 EXPORT_CHECKPOINT=last GAIL_STEPS=6000 VARIANT_STEPS=3000 BC_STEPS=200 N_STEPS=1000 \
#     RUNS=/tmp/runs MODELS=/tmp/models scripts/train_env.sh Hopper    # a smoke run (a few minutes)
#
# A product already in $MODELS is not made again and every job resumes from its checkpoints, so an interrupted run
# is started again as is. Checkpoints go to $RUNS/<env>_<agent> (default training_runs/, ignored by git); bundles
# to $MODELS/<env> (default models/; training seeds other than 0 under $MODELS/<env>/seed<k>/).
set -euo pipefail
ENV=${1:?usage: scripts/train_env.sh Hopper|HalfCheetah|Walker2d|Ant|Humanoid|path/to/task.yaml}
cd "$(dirname "$0")/.."
args=(--env "$ENV" --seeds ${SEEDS:-0} --runs "${RUNS:-training_runs}" --models "${MODELS:-models}"
      --expert-steps "${EXPERT_STEPS:-1000000}" --expert-algorithm "${EXPERT_ALGORITHM:-sac}"   # sbx-tqc: the experts being trained now
      --export-checkpoint "${EXPORT_CHECKPOINT:-best}"
      --bc-steps "${BC_STEPS:-20000}")
[ -n "${GAIL_STEPS:-}" ] && args+=(--gail-steps "$GAIL_STEPS")
[ -n "${VARIANT_STEPS:-}" ] && args+=(--variant-steps "$VARIANT_STEPS")
[ -n "${N_STEPS:-}" ] && args+=(--n-steps "$N_STEPS")
[ -n "${GAIL_ENVS:-}" ] && args+=(--gail-envs "$GAIL_ENVS")   # 8: GAIL about 2x faster (the shipped used 1)
[ -n "${RAY_ADDRESS:-}" ] && args+=(--address "$RAY_ADDRESS")
exec "${IMPLANT_TRAIN:-.venv/bin/implant-train}" pipeline "${args[@]}"
