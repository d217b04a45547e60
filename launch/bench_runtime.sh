#!/usr/bin/env bash
# Runtime timing against the emulated UR controller at 125 Hz and 500 Hz -> bench_runtime.json.
#   bash launch/bench_runtime.sh [CHECKPOINT_DIR]
# Without a checkpoint the policy step is the scripted oracle (the runtime's own overhead).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
ARGS=(--out "${OUT:-bench_runtime.json}" --seconds "${SECONDS_PER_RATE:-8}")
if [[ $# -ge 1 ]]; then ARGS+=(--checkpoint "$1"); fi
JAX_PLATFORMS=${JAX_PLATFORMS:-cpu} MUJOCO_GL=${MUJOCO_GL:-egl} PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl} \
  exec "$PY" launch/bench_runtime.py "${ARGS[@]}"
