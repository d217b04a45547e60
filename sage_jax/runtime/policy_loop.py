"""The policy loop at the control rate (``--frequency``, normally the policy's ``spec.fps``).

Every tick: the newest camera frame (with its capture time) and the newest robot state make an
observation; ``policy.step`` advances the stage estimate on every frame and samples an action
chunk every ``steps_per_chunk`` ticks (default ``spec.n_action_steps``).  Row ``j`` of a chunk is
the action for ``t_obs + j / spec.fps`` (``t_obs`` = the frame's capture time); rows already due
(not later than ``now + drop_margin``) are dropped and the rest replace the servo loop's unexecuted
tail.  If all rows are late the last one is sent one servo period ahead (counted as ``late_chunks``).
With ``temporal_ensemble`` > 0, overlapping predictions for the same tick are averaged with weights
``exp(-temporal_ensemble * i)`` (i = 0 for the oldest prediction, as in ACT).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Optional

import numpy as np

from sage_jax.runtime import interpolation
from sage_jax.runtime.safety import RuntimeFault


@dataclasses.dataclass
class PolicyLoopConfig:
    frequency: float  # Hz
    steps_per_chunk: int
    inference_budget: float  # s; a step over it is a fault
    max_frame_age: float  # s
    max_duration: float  # s per episode
    drop_margin: float = 0.01  # s
    temporal_ensemble: float = 0.0  # 0 = off
    camera_name: str = "camera0"
    action_dt: float = 0.0  # s between chunk rows: 1 / the policy's training fps (0 = 1 / frequency)


@dataclasses.dataclass
class EpisodeResult:
    ticks: int = 0
    chunks: int = 0
    late_chunks: int = 0
    dropped_actions: int = 0
    latencies_ms: list = dataclasses.field(default_factory=list)  # every policy.step
    chunk_latencies_ms: list = dataclasses.field(default_factory=list)  # steps that sampled a chunk
    stages: list = dataclasses.field(default_factory=list)
    task_status: Optional[dict] = None
    end_reason: str = ""


class _Ensembler:
    def __init__(self, coef: float):
        self.coef = float(coef)
        self.preds: dict[int, list[np.ndarray]] = {}

    def add(self, first_tick: int, chunk: np.ndarray) -> np.ndarray:
        out = []
        for j, a in enumerate(chunk):
            lst = self.preds.setdefault(first_tick + j, [])
            lst.append(np.asarray(a, np.float64))
            w = np.exp(-self.coef * np.arange(len(lst)))
            w /= w.sum()
            arr = np.stack(lst)
            mean = (w[:, None] * arr).sum(0)
            quats = np.stack([interpolation.rotvec_to_quat(p[3:6]) for p in lst])
            quats *= np.sign(quats @ quats[0])[:, None] + (quats @ quats[0] == 0)[:, None]
            q = (w[:, None] * quats).sum(0)
            mean[3:6] = interpolation.quat_to_rotvec(q / np.linalg.norm(q))
            out.append(mean)
        for t in [t for t in self.preds if t < first_tick]:
            del self.preds[t]
        return np.stack(out)


def _check_output(out, spec, sampled: bool) -> None:
    probs = np.asarray(out.stage_probs)
    if probs.shape != (spec.num_stages,):
        raise RuntimeFault("exception", f"policy.step returned stage_probs of shape {probs.shape}, expected "
                                        f"({spec.num_stages},) for stages {list(spec.stage_names)}")
    if sampled:
        if out.action_chunk is None:
            raise RuntimeFault("exception", "policy.step(sample_chunk=True) returned action_chunk=None")
        chunk = np.asarray(out.action_chunk)
        if chunk.ndim != 2 or chunk.shape[1] != 7 or chunk.shape[0] < 1:
            raise RuntimeFault("exception", f"policy.step returned action_chunk of shape {chunk.shape}, expected "
                                            "[n_action_steps, 7] (xyz, axis-angle, gripper width)")
        if not np.all(np.isfinite(chunk)):
            raise RuntimeFault("non_finite_target", "policy returned a non-finite action chunk "
                                                    f"(first row {np.array2string(chunk[0], precision=4)}); "
                                                    "refusing to send it")


class PolicyLoop:
    def __init__(self, policy, backend, camera, servo, supervisor, config: PolicyLoopConfig, *, recorder=None,
                 log=print):
        self.policy = policy
        self.backend = backend
        self.camera = camera
        self.servo = servo
        self.sup = supervisor
        self.cfg = config
        self.recorder = recorder
        self.log = log

    def observation(self):
        frame = self.camera.latest()
        state = self.backend.state()
        obs = {"rgb": {self.cfg.camera_name: frame.image}, "proprio": state.proprio()}
        return frame, state, obs

    def warm_up(self, steps: int = 3) -> list[float]:
        """Run the compiled step on real observations before the arm moves; then reset the policy."""
        lat = []
        for _ in range(max(1, steps)):
            _, _, obs = self.observation()
            t0 = time.monotonic()
            out = self.policy.step(obs, sample_chunk=True)
            lat.append(time.monotonic() - t0)
            _check_output(out, self.policy.spec, True)
        self.policy.reset()
        return lat

    def run_episode(self, inject_stage: Optional[int] = None) -> EpisodeResult:
        cfg, sup = self.cfg, self.sup
        dt = 1.0 / cfg.frequency
        res = EpisodeResult()
        ens = _Ensembler(cfg.temporal_ensemble) if cfg.temporal_ensemble > 0 else None
        chunk, chunk_tick = None, 0
        t_start = time.monotonic()
        next_tick = t_start
        k = 0
        while not sup.stopping:
            now = time.monotonic()
            if now - t_start >= cfg.max_duration:
                res.end_reason = f"max_duration {cfg.max_duration:g} s reached"
                break
            frame, state, obs = self.observation()
            age = now - frame.timestamp
            if age > cfg.max_frame_age:
                raise RuntimeFault("camera_stale", f"{self.camera.name}: newest frame is {1e3 * age:.0f} ms old, over "
                                                   f"--max_frame_age {1e3 * cfg.max_frame_age:.0f} ms")
            sample = k % cfg.steps_per_chunk == 0
            sup.inference_started()
            try:
                out = self.policy.step(obs, sample_chunk=sample, inject_stage=inject_stage)
            finally:
                latency = sup.inference_ended()
            if sup.stopping:
                break
            res.latencies_ms.append(1e3 * latency)
            if latency > cfg.inference_budget:
                raise RuntimeFault("inference_over_budget", f"policy step took {1e3 * latency:.0f} ms, over the budget "
                                                            f"of {1e3 * cfg.inference_budget:.0f} ms (--inference_budget)")
            _check_output(out, self.policy.spec, sample)
            probs = np.asarray(out.stage_probs, np.float32)
            if sample:
                res.chunk_latencies_ms.append(1e3 * latency)
                chunk = np.asarray(out.action_chunk, np.float64)
                chunk_tick = k
                if ens is not None:
                    chunk = ens.add(k, chunk)
                times = frame.timestamp + (cfg.action_dt or dt) * np.arange(len(chunk))
                keep = times > time.monotonic() + cfg.drop_margin
                res.dropped_actions += int((~keep).sum())
                if keep.any():
                    self.servo.schedule(times[keep], chunk[keep])
                else:
                    res.late_chunks += 1
                    self.servo.schedule([time.monotonic() + self.servo.dt], chunk[-1:])
                res.chunks += 1
            j = min(k - chunk_tick, len(chunk) - 1)
            action = chunk[j].astype(np.float32)
            stage = int(np.argmax(probs))
            res.stages.append(stage)
            if self.recorder is not None:
                self.recorder.add(frame.image, obs["proprio"], action, probs)
            status = self.backend.task_status()
            if status is not None:
                res.task_status = dataclasses.asdict(status)
                if status.done:
                    res.end_reason = ("task done: " + ("failed" if status.failed else "success") +
                                      f", {status.stages_completed} stage(s) completed")
                    res.ticks = k + 1
                    break
            k += 1
            res.ticks = k
            next_tick += dt
            delay = next_tick - time.monotonic()
            if delay > 0:
                sup.finished.wait(delay)
            else:
                next_tick = time.monotonic()
        if not res.end_reason:
            res.end_reason = "stopped"
        return res
