#!/usr/bin/env bash
# Quick start: the whole pipeline on the simulated push_buttons task, in minutes on a CPU.
# collect a small demonstration set -> train a small SAGE -> evaluate closed loop -> print the table.
#   bash launch/quickstart.sh [OUT_DIR]          (default runs/quickstart; rerunning resumes every step)
set -euo pipefail
cd "$(dirname "$0")/.."
bash launch/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl}
PY=.venv/bin/python
OUT=${1:-runs/quickstart}
EPISODES=${EPISODES:-60}
TRIALS=${TRIALS:-10}
echo "== 1/3 collect $EPISODES push_buttons demonstrations -> $OUT/data"
$PY -m sage_jax.collect --task push_buttons --episodes "$EPISODES" --image_size 64 --out "$OUT/data"
echo "== 2/3 train SAGE (configs/sim_cpu.py:quick) -> $OUT/sage"
$PY -m sage_jax.train --config configs/sim_cpu.py:quick --workdir "$OUT/sage" --config.dataset="$OUT/data"
echo "== 3/3 evaluate $TRIALS closed-loop trials -> $OUT/eval"
$PY -m sage_jax.evaluate --checkpoint "$OUT/sage" --task push_buttons --trials "$TRIALS" --out "$OUT/eval"
echo
cat "$OUT/eval/"*.md
