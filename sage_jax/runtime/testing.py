"""Scripted stand-ins for testing and benchmarking the runtime without a trained model.

* :class:`ButtonsOraclePolicy` -- a PolicyLike for push_buttons that reads the button positions and
  the completed-stage count from the sim env (an oracle, not a learned policy) and plans chunks of
  waypoints (hover, press, rise); fault injection: NaN chunk, out-of-workspace chunk, slow step.
* :class:`ProbePolicy` -- the real Policy's step (so its latency and stage estimate are real) with
  the oracle's actions, for timing a checkpoint whose actions do not fit the scene.
* :class:`StallableCamera` -- wraps a camera; ``stall()`` freezes its newest frame.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from sage_jax.policy_api import PolicyOutput, PolicySpec

ORDER = ("yellow", "pink", "blue")
HOVER_Z = 0.09
PRESS_Z = 0.034  # cap top is 0.045; 0.011 of travel counts as a press (>= 0.008)
SPEED = 0.2  # m/s along the planned path


class ButtonsOraclePolicy:
    """Chunks of waypoints towards the next button: hover above it, press down, come back up."""

    def __init__(self, env, *, n_action_steps: int = 8, fps: float = 10.0, latency: float = 0.0, lock=None,
                 nan_at_chunk: int | None = None, offset_at_chunk: int | None = None,
                 slow_at_step: int | None = None, slow_latency: float = 1.0, image_hw=(96, 96),
                 stage_names=("press_yellow", "press_pink", "press_blue"), task: str = "push_buttons"):
        self.env = env
        self.lock = lock or threading.RLock()
        self.spec = PolicySpec(task=task, fps=fps, cameras={"camera0": (image_hw[0], image_hw[1], 3)},
                               proprio_dim=7, action_dim=7, stage_names=tuple(stage_names),
                               n_obs_steps=2, n_action_steps=n_action_steps, horizon=16)
        self.latency = latency
        self.nan_at_chunk = nan_at_chunk
        self.offset_at_chunk = offset_at_chunk
        self.slow_at_step = slow_at_step
        self.slow_latency = slow_latency
        self.steps = 0
        self.chunks = 0
        self.rot = None
        self.calls = []  # (sample_chunk, inject_stage)
        self.armed = False

    def reset(self, seed: int | None = None) -> None:
        self.rot = None
        self.steps = 0  # fault injections count from the end of the warm-up (its reset())
        self.chunks = 0
        self.armed = True

    def _status(self):
        with self.lock:
            _, completed, _, _ = self.env.status()
            positions = {b: np.array(p, float) for b, p in self.env.task.positions.items()}
            depressed = any(d > 0.004 for d in self.env.task.depression.values())
        return completed, positions, depressed

    def step(self, observation, *, sample_chunk, inject_stage=None):
        self.calls.append((bool(sample_chunk), inject_stage))
        assert observation["rgb"]["camera0"].shape == tuple(self.spec.cameras["camera0"])
        assert observation["rgb"]["camera0"].dtype == np.uint8
        proprio = np.asarray(observation["proprio"], np.float64)
        assert proprio.shape == (7,)
        if self.rot is None:
            self.rot = proprio[3:6].copy()
        delay = self.latency
        if self.armed and self.slow_at_step is not None and self.steps >= self.slow_at_step:
            delay = self.slow_latency
        if delay:
            time.sleep(delay)
        self.steps += 1
        completed, positions, depressed = self._status()
        stage = min(completed, 2) if inject_stage is None else int(inject_stage)
        probs = np.full(3, 0.05, np.float32)
        probs[stage] = 0.9
        if not sample_chunk:
            return PolicyOutput(probs, None)
        chunk = self._plan(proprio, completed, positions, depressed)
        if self.armed and self.nan_at_chunk is not None and self.chunks >= self.nan_at_chunk:
            chunk[:, 0] = np.nan
        if self.armed and self.offset_at_chunk is not None and self.chunks >= self.offset_at_chunk:
            chunk[:, 2] += 2.0  # 2 m up: far outside any workspace box
        self.chunks += 1
        return PolicyOutput(probs, chunk.astype(np.float32))

    def _plan(self, proprio, completed, positions, depressed):
        n, dt = self.spec.n_action_steps, 1.0 / self.spec.fps
        p = proprio[:3].copy()
        out = []
        goal_b = ORDER[min(completed, 2)]
        goal = positions[goal_b]
        going_up = depressed  # a button is down: come back up first
        width = 0.08
        for _ in range(n):
            width = 0.08
            if completed >= 3:
                tgt = np.array([p[0], p[1], HOVER_Z])
            elif going_up:
                tgt = np.array([p[0], p[1], HOVER_Z])
                if p[2] >= HOVER_Z - 1e-3:
                    going_up = False
            else:
                horiz = np.hypot(*(goal[:2] - p[:2]))
                if horiz > 0.004:
                    z = max(p[2], HOVER_Z) if horiz > 0.02 else HOVER_Z
                    tgt = np.array([goal[0], goal[1], z])
                    if p[2] > HOVER_Z + 0.01:
                        tgt[2] = HOVER_Z
                else:
                    tgt = np.array([goal[0], goal[1], PRESS_Z])
                    width = 0.0  # press with the fingers closed (exercises the gripper output)
            d = tgt - p
            dist = np.linalg.norm(d)
            step = SPEED * dt
            p = tgt if dist <= step else p + d / dist * step
            out.append(np.concatenate([p, self.rot, [width]]))
        return np.stack(out)


class StallableCamera:
    """Wraps a started-or-not camera; after ``stall()`` the newest frame stops updating."""

    def __init__(self, inner):
        self.inner = inner
        self.name = f"stallable({inner.name})"
        self._stalled = None
        self.stalled_at = None

    @property
    def fps(self):
        return self.inner.fps

    def start(self, timeout=10.0):
        self.inner.start(timeout)
        return self

    def stop(self):
        self.inner.stop()

    def stall(self):
        self._stalled = self.inner.latest()
        self.stalled_at = time.monotonic()

    def latest(self):
        return self._stalled if self._stalled is not None else self.inner.latest()

    def age(self, now=None):
        if self._stalled is None:
            return self.inner.age(now)
        return (time.monotonic() if now is None else now) - self._stalled.timestamp

    @property
    def error(self):
        return self.inner.error




class ProbePolicy:
    """``real``'s stage estimate and latency, ``oracle``'s actions (both see every observation)."""

    def __init__(self, real, env, lock=None, **oracle_kw):
        self.real = real
        self.spec = real.spec
        hw = tuple(real.spec.cameras[next(iter(real.spec.cameras))])[:2]
        self.oracle = ButtonsOraclePolicy(env, lock=lock, n_action_steps=real.spec.n_action_steps, fps=real.spec.fps,
                                          image_hw=hw, stage_names=real.spec.stage_names, task=real.spec.task,
                                          **oracle_kw)

    def reset(self, seed: int | None = None) -> None:
        self.real.reset(seed)
        self.oracle.reset(seed)

    def step(self, observation, *, sample_chunk, inject_stage=None):
        out = self.real.step(observation, sample_chunk=sample_chunk, inject_stage=inject_stage)
        ora = self.oracle.step(observation, sample_chunk=sample_chunk,
                               inject_stage=None if inject_stage is None else min(int(inject_stage), 2))
        return PolicyOutput(np.asarray(out.stage_probs, np.float32), ora.action_chunk)
