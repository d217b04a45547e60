#!/usr/bin/env bash
# The test suite (the README's test command): sets up .venv if needed, then runs pytest on CPU.
#   bash launch/test.sh [pytest args]
set -euo pipefail
cd "$(dirname "$0")/.."
bash launch/setup.sh
export JAX_PLATFORMS=cpu MUJOCO_GL=egl PYOPENGL_PLATFORM=egl
exec .venv/bin/python -m pytest -q -m "not manual" "$@"
