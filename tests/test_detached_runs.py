"""The test suite's background runs (conftest._run_detached) end with the process that started them, even
when it is SIGKILLed and no atexit handler runs."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

STARTER = """
import os, signal, sys, time
sys.path.insert(0, sys.argv[1])
from conftest import _run_detached
_run_detached(["sh", "-c", 'echo $$ > "$0.part" && mv "$0.part" "$0"; exec sleep 600', sys.argv[2]], sys.argv[3], sys.argv[4])
while not os.path.exists(sys.argv[2]):
    time.sleep(0.01)
if sys.argv[5] == "kill":
    os.kill(os.getpid(), signal.SIGKILL)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie waits for init to reap it, it is not running
        return f.read().split(")")[-1].split()[0] != "Z"


def _start(tmp_path, how):
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(tmp_path), SAGE_TEST_MODELS_DIR=str(tmp_path))
    paths = [tmp_path / n for n in ("pid", "run.log", "run.rc")]
    starter = subprocess.run([sys.executable, "-c", STARTER, str(Path(__file__).parent), *map(str, paths), how],
                             env=env, timeout=60)
    return starter, paths


def _wait_until(done, timeout_s: float) -> None:
    """Polls ``done()`` until it is true or ``timeout_s`` has passed (the caller asserts which)."""
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        time.sleep(0.1)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="the watchdog reads /proc")
def test_a_sigkilled_starter_stops_its_run(tmp_path):
    starter, (pid, log, rc) = _start(tmp_path, "kill")
    assert starter.returncode == -9
    child = int(pid.read_text())
    _wait_until(rc.exists, 15)
    assert rc.exists(), "no status was written after the process that started the run was killed"
    assert rc.read_text().strip() == "killed"
    assert "which started this run, exited" in log.read_text()
    _wait_until(lambda: not _alive(child), 5)
    assert not _alive(child), "the run outlived the process that started it"


def test_a_starter_that_exits_stops_its_run(tmp_path):
    starter, (pid, log, rc) = _start(tmp_path, "exit")
    assert starter.returncode == 0
    child = int(pid.read_text())
    _wait_until(lambda: not _alive(child), 5)
    assert not _alive(child), "atexit did not stop the run"


def test_a_run_that_ends_writes_its_status(tmp_path):
    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import _run_detached
    log, rc = tmp_path / "run.log", tmp_path / "run.rc"
    _run_detached(["sh", "-c", "echo hello; exit 3"], log, rc)
    _wait_until(rc.exists, 15)
    assert rc.read_text().strip() == "3"
    assert log.read_text().strip() == "hello"
