#!/usr/bin/env bash
# Idempotent set-up on a fresh Debian machine: system packages (MuJoCo's EGL renderer, headless Chromium for
# the labeling-page test) and a virtual environment .venv with sage_jax installed in editable mode.
#   bash launch/setup.sh            # then use .venv/bin/python
set -euo pipefail
cd "$(dirname "$0")/.."
need=()
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libglx-mesa0 chromium chromium-driver; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "[setup] apt-get install ${need[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "[setup] missing system packages (install them as root): ${need[*]}" >&2
  fi
fi
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv"
  "$PY" -m venv .venv
fi
stamp=.venv/.sage_jax_installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "[setup] installing sage_jax and its dependencies into .venv"
  .venv/bin/pip install -q --upgrade pip 2>&1 | grep -v "^WARNING: Location" || true
  .venv/bin/pip install -q -e ".[test]" 2>&1 | grep -v "^WARNING: Location" || true
  .venv/bin/python -c "import sage_jax, jax, flax, optax, orbax.checkpoint, mujoco, rtde_control" 
  touch "$stamp"
fi
