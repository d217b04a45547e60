#!/usr/bin/env bash
# The labeling ablation (SAGE, issue 4): on sort_blocks with 157 episodes, b in {2,5,10,20,40},
# active vs random selection x soft vs hard labels, and the δ sweep at b=20.
# Resumable: rerun the same command; collected episodes, trained models and finished cells are kept.
#
#   launch/ablation_labeling.sh [OUT]              # default OUT=runs/ablation_labeling
#   TINY=1 launch/ablation_labeling.sh /tmp/abl    # a minutes-long smoke run on the synthetic dataset
#   # CPU-sized (2 cores): 64 px frames, the small models, one cell
#   IMAGE_SIZE=64 CONFIG=configs/autolabel.py:small,crop=56 \
#     ENCODER_CONFIG=configs/autolabel.py:encoder,small,crop=56,steps=800 BUDGETS=20 DELTAS=1 \
#     launch/ablation_labeling.sh runs/ablation_labeling --only active_d1_b20
#   # a person-like annotator who misplaces each boundary by ~0.5 s (its own OUT)
#   launch/ablation_labeling.sh runs/ablation_labeling_noisy --annotator_noise_s 0.5
#
# Outputs: OUT/results.json, OUT/results.md (the table), OUT/ablation.png, OUT/cells/*/report/timelines/*.png
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
OUT=${1:-runs/ablation_labeling}
mkdir -p "$OUT"

if [[ "${TINY:-0}" == "1" ]]; then
  DATA="$OUT/data/synthetic"
  "$PY" -c "from sage_jax.data.synthetic import make_synthetic_dataset as m; m('$DATA', episodes=${EPISODES:-10}, image_size=32)"
  exec "$PY" launch/ablation_labeling.py --dataset "$DATA" --out "$OUT" \
    --budgets "${BUDGETS:-2,3}" --deltas "${DELTAS:-0,1}" --sweep_budget "${SWEEP_BUDGET:-3}" \
    --config "configs/autolabel.py:tiny,steps=${STEPS:-30}" \
    --encoder_config "configs/autolabel.py:tiny,encoder,steps=${STEPS:-30}" "${@:2}"
fi

DATA=${DATA:-$OUT/data/sort_blocks}
"$PY" -m sage_jax.collect --task sort_blocks --episodes "${EPISODES:-157}" --image_size "${IMAGE_SIZE:-96}" \
  --out "$DATA" --workers "${WORKERS:-4}"
exec "$PY" launch/ablation_labeling.py --dataset "$DATA" --out "$OUT" \
  --budgets "${BUDGETS:-2,5,10,20,40}" --deltas "${DELTAS:-0,0.1,0.3,1,1.7,2.3}" --sweep_budget 20 \
  --config "${CONFIG:-configs/autolabel.py}" --encoder_config "${ENCODER_CONFIG:-configs/autolabel.py:encoder}" "${@:2}"
