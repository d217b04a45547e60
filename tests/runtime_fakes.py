"""Shared setup for the runtime tests (the scripted stand-ins live in sage_jax.runtime.testing)."""

from __future__ import annotations

import faulthandler
import threading
import time

import pytest

from sage_jax.runtime.testing import ButtonsOraclePolicy, ProbePolicy, StallableCamera  # noqa: F401


@pytest.fixture(autouse=True)
def bounded_test(request):
    """Hard bound per test (no pytest-timeout here): dump every thread's stack and exit the process if a
    test runs longer than the module's TEST_TIMEOUT_S (default 120 s), so nothing can hang CI."""
    faulthandler.dump_traceback_later(getattr(request.module, "TEST_TIMEOUT_S", 120.0), exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


class InjectWhen:
    """Run ``action`` (once) as soon as ``predicate()`` holds; records the time it fired."""

    def __init__(self, predicate, action, timeout: float = 60.0):
        self.t = None
        self._cancel = threading.Event()

        def body():
            deadline = time.monotonic() + timeout
            while not self._cancel.is_set() and time.monotonic() < deadline:
                if predicate():
                    self.t = time.monotonic()
                    action()
                    return
                time.sleep(0.005)

        self._thread = threading.Thread(target=body, name="inject", daemon=True)
        self._thread.start()

    def cancel(self):
        self._cancel.set()
        self._thread.join(timeout=5)


def moving(policy, steps: int = 10):
    """True once the policy loop (after the warm-up) has made ``steps`` steps: the arm is being driven."""
    return lambda: policy.armed and policy.steps >= steps

BOX_LOW = (-0.8, -0.5, 0.02)
BOX_HIGH = (-0.1, 0.5, 0.5)


def make_push_buttons_env(seed: int = 0):
    import pytest

    sim = pytest.importorskip("sage_jax.sim", reason="sage_jax.sim (MuJoCo tasks) is not there yet")
    try:
        env = sim.make_env("push_buttons", seed=seed, image_size=96)
    except Exception as e:  # noqa: BLE001 -- e.g. no GL on this machine
        pytest.skip(f"sage_jax.sim.make_env('push_buttons') failed: {e}")
    env.reset(seed=seed)
    return env


def check_recording(root, *, min_ticks: int = 1):
    """The recording is a valid dataset whose last episode has predicted-stage labels."""
    from sage_jax.data.dataset import Dataset
    from sage_jax.runtime.recorder import PENDING
    import pathlib

    ds = Dataset.open(root)
    ds.validate()
    assert len(ds) >= 1, "nothing recorded"
    assert ds.lengths[-1] >= min_ticks, ds.lengths
    lab = ds.read_labels(len(ds) - 1)
    assert lab is not None and lab.source == "auto" and lab.stage.shape == (ds.lengths[-1],)
    pending = pathlib.Path(root) / PENDING
    assert not pending.exists() or not any(pending.iterdir()), "an episode was left unfinalised"
    return ds
