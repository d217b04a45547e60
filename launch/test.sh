#!/usr/bin/env bash
# The test suite (the README's test command): sets up .venv if needed, then runs pytest on CPU.
# The timing-sensitive robot-runtime and emulator tests run in their own pytest process, so that the
# heavy JAX training tests (threads, memory, renderer garbage) cannot stall their real-time loops.
#   bash launch/test.sh [pytest args]     (with args: one pytest run with exactly those args)
set -uo pipefail
cd "$(dirname "$0")/.."
bash launch/setup.sh || exit 1
export JAX_PLATFORMS=cpu MUJOCO_GL=egl PYOPENGL_PLATFORM=egl
PYTEST=(.venv/bin/python -m pytest -q -m "not manual and not long" -p no:cacheprovider)
if [ $# -gt 0 ]; then exec "${PYTEST[@]}" "$@"; fi
realtime=(tests/test_emulator.py tests/test_emulator_units.py tests/test_runtime_*.py)
ignore=()
for f in "${realtime[@]}"; do ignore+=(--ignore "$f"); done
# These drive real-time loops (125/500 Hz) on 2 shared cores; a test that misses a deadline once is
# rerun up to twice (reported as "rerun" in the summary) -- a deterministic failure still fails.
"${PYTEST[@]}" --reruns 2 "${realtime[@]}"; rt=$?
# The rest is bound by XLA compilation, which uses one core: two pytest-xdist workers keep both busy
# (SAGE_TEST_WORKERS=0 runs them in this process). --dist loadgroup keeps the tests of one xdist_group
# (those on the trained-model fixtures) in one worker, so the models are trained once.
# --durations: the log names the slowest tests, where the suite's time goes
workers=${SAGE_TEST_WORKERS:-2}
xdist=()
[ "$workers" -gt 0 ] && xdist=(-n "$workers" --dist loadgroup)
"${PYTEST[@]}" "${xdist[@]}" --durations=25 tests "${ignore[@]}"; rest=$?
echo "runtime/emulator tests: exit $rt; other tests: exit $rest"
[ $rt -eq 0 ] && [ $rest -eq 0 ]
