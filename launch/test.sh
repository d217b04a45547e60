#!/usr/bin/env bash
# The test suite (the README's test command): sets up .venv if needed, then runs pytest on CPU.
# The timing-sensitive robot-runtime and emulator tests run in their own pytest process, so that the
# heavy JAX training tests (threads, memory, renderer garbage) cannot stall their real-time loops.
#   bash launch/test.sh [pytest args]     (with args: one pytest run with exactly those args)
set -uo pipefail
cd "$(dirname "$0")/.."
case "${SAGE_TEST_XLA_OPT:-0}" in
  0|1|2|3|default) ;;
  *) echo "launch/test.sh: SAGE_TEST_XLA_OPT=$SAGE_TEST_XLA_OPT: expected an XLA backend optimisation level 0-3" \
       "or 'default'" >&2; exit 2 ;;
esac
bash launch/setup.sh || exit 1
export JAX_PLATFORMS=cpu MUJOCO_GL=egl PYOPENGL_PLATFORM=egl
PYTEST=(.venv/bin/python -m pytest -q -m "not manual and not long" -p no:cacheprovider)
# xla_flags_at LEVEL: XLA_FLAGS with the backend optimisation level LEVEL (0-3), or as they are for 'default'
xla_flags_at() { if [ "$1" = default ]; then echo "${XLA_FLAGS:-}"; else echo "${XLA_FLAGS:-} --xla_backend_optimization_level=$1"; fi; }
# With args, programs compile at XLA's default level, as the real-time tests do in the full run below, unless
# SAGE_TEST_XLA_OPT names one (e.g. SAGE_TEST_XLA_OPT=0 bash launch/test.sh tests/test_train.py).
if [ $# -gt 0 ]; then XLA_FLAGS=$(xla_flags_at "${SAGE_TEST_XLA_OPT:-default}") exec "${PYTEST[@]}" "$@"; fi
realtime=(tests/test_emulator.py tests/test_emulator_units.py tests/test_runtime_*.py)
ignore=()
for f in "${realtime[@]}"; do ignore+=(--ignore "$f"); done
# These drive real-time loops (125/500 Hz) on 2 shared cores; a test that misses a deadline once is
# rerun up to twice (reported as "rerun" in the summary) -- a deterministic failure still fails.
"${PYTEST[@]}" --reruns 2 "${realtime[@]}"; rt=$?
# The rest is bound by XLA compilation, which uses one core: two pytest-xdist workers keep both busy
# (SAGE_TEST_WORKERS=0 runs them in this process). The trained-model fixtures' two runs start at collection
# and train in the background beside them (tests/conftest.py); --dist loadgroup keeps the tests that wait for
# them (one xdist_group) in one worker.
# XLA's backend optimisation level 0 compiles in about half the time, and most of these tests run their
# programs a few times only; the fixtures' long trainings run at the default level (tests/conftest.py).
# SAGE_TEST_XLA_OPT=N compiles them at level N instead, SAGE_TEST_XLA_OPT=default at XLA's own.
# --durations: the log names the slowest tests, where the suite's time goes
workers=${SAGE_TEST_WORKERS:-2}
xdist=()
[ "$workers" -gt 0 ] && xdist=(-n "$workers" --dist loadgroup)
XLA_FLAGS=$(xla_flags_at "${SAGE_TEST_XLA_OPT:-0}") "${PYTEST[@]}" "${xdist[@]}" --durations=25 tests "${ignore[@]}"; rest=$?
echo "runtime/emulator tests: exit $rt; other tests: exit $rest"
[ $rt -eq 0 ] && [ $rest -eq 0 ]
