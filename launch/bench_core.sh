#!/usr/bin/env bash
# Core benchmark for configs/dp_reference.py, with the peer (LeRobot's DiffusionPolicy, PyTorch) in the same run.
#   bash launch/bench_core.sh                     # writes bench_core.json (and bench_peer.json if the peer venv exists)
# The peer runs twice: as shared/bench/peer_lerobot_dp.py is (float32), and its training under
# torch.autocast(bfloat16) (launch/peer_autocast.py -> bench_peer_autocast.json), the counterpart of
# sage_jax's model.matmul_dtype=bfloat16 rows.
# Env: PEER_PYTHON (default: peer_venv/bin/python beside the repo, or /work/peer_venv/bin/python),
#      TRAIN_ITERS, INFER_ITERS, PEER=0 to skip the peer. The peer's venv: see the header of
#      shared/bench/peer_lerobot_dp.py (pip install lerobot==0.4.4 in its own venv).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || PY=python3
TRAIN_ITERS=${TRAIN_ITERS:-8}
INFER_ITERS=${INFER_ITERS:-20}
"$PY" launch/bench_core.py --out bench_core.json --train_iters "$TRAIN_ITERS" --infer_iters "$INFER_ITERS"
PEER_SCRIPT=../shared/bench/peer_lerobot_dp.py
PEER_PYTHON=${PEER_PYTHON:-}
for cand in peer_venv/bin/python ../peer_venv/bin/python /work/peer_venv/bin/python; do
  [ -z "$PEER_PYTHON" ] && [ -x "$cand" ] && PEER_PYTHON=$cand
done
if [ "${PEER:-1}" != 0 ] && [ -n "$PEER_PYTHON" ] && [ -f "$PEER_SCRIPT" ]; then
  echo "[bench_core] peer: $PEER_PYTHON $PEER_SCRIPT" >&2
  "$PEER_PYTHON" "$PEER_SCRIPT" --train-iters "$TRAIN_ITERS" --train-warmup 2 --infer-iters "$INFER_ITERS" \
      --infer-warmup 3 --skip-select-action --out bench_peer.json > /dev/null
  "$PEER_PYTHON" launch/peer_autocast.py "$PEER_SCRIPT" --train-iters "$TRAIN_ITERS" --train-warmup 2 --infer-iters 2 \
      --infer-warmup 1 --batch-sizes 64,16 --skip-select-action --out bench_peer_autocast.json > /dev/null
  "$PY" launch/compare_peer.py bench_core.json bench_peer.json bench_peer_autocast.json
else
  echo "[bench_core] peer venv not found (PEER_PYTHON); bench_core.json has sage_jax's numbers only" >&2
fi
