"""``python -m sage_jax.run_robot``: flag errors exit 2 with a message naming the flag (no model needed)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from runtime_fakes import bounded_test  # noqa: F401  (autouse: a hard per-test time bound)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _cli(*args, timeout=60):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "sage_jax.run_robot", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args,needle", [
    (["--checkpoint", "/nonexistent", "--lookahead", "0.5"], "--lookahead"),
    (["--checkpoint", "/nonexistent", "--gain", "50"], "--gain"),
    (["--checkpoint", "/nonexistent", "--workspace_low", "1 2"], "--workspace_low"),
    (["--checkpoint", "/nonexistent", "--inject_states", "a b"], "--inject_states"),
    (["--checkpoint", "/nonexistent", "--robot", "ur5", "--camera", "sim"], "--camera sim"),
    (["--checkpoint", "/nonexistent", "--robot", "sim", "--camera", "sim"], "--checkpoint"),
    (["--checkpoint", "/nonexistent,", "--robot", "sim", "--camera", "sim"], "an empty name in the comma-separated"),
])
def test_cli_flag_errors_exit_2_naming_the_flag(args, needle):
    p = _cli(*args)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert needle in p.stdout + p.stderr
    assert "Traceback" not in p.stdout + p.stderr
