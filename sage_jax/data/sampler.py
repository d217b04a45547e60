"""Window sampler: batches of L consecutive frames for the state recurrence.

For a window ending at frame t (its last scanned frame) a sample holds
  * images and proprio of frames t−L−n_obs+2 .. t (edge-padded before frame 0),
  * the action chunk (``horizon`` actions from frame s−n_obs+1) of each of the last
    ``diffusion_frames`` window frames s (edge-padded after the last frame),
  * stage targets q_s of the L window frames and the previous-stage input of the first.
Window ends follow Diffusion Policy's padding: pad before = n_obs_steps − 1 and
pad after = n_action_steps − 1, i.e. t ∈ [0, T − horizon + n_action_steps + n_obs_steps − 2].

Batches are a deterministic function of (seed, step), so a resumed run sees exactly
the batches an uninterrupted run would have seen.

Stale previous stage (``stage_prev_lag=(p, k)``, off by default): with probability p a window's
previous-stage input is the label of 1..k frames further back instead of q_{t-1}. Away from a stage
boundary that is the same label; just after one it is the stage before the boundary, so the state
transition also learns to catch up when its own estimate missed a transition by a few frames (in closed
loop a policy's own press or grasp looks a little different from the demonstrator's).

Missed actions (``skip_missed_actions``, off by default): each sample also holds ``action_weight``
[diffusion_frames, horizon], the episode's ``action_weight`` at the chunk's frames (`Dataset`), which the
denoiser's loss uses as per-action weights: actions recorded during a simulated expert's missed attempt
(weight 0) then train nothing, while their frames still give the state targets.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
from typing import Sequence

import numpy as np

from sage_jax.data.action_frame import chunk_frames
from sage_jax.data.dataset import Dataset, DatasetError
from sage_jax.data.transforms import DataTransform
from sage_jax.labeling.soft_labels import soft_labels


@dataclasses.dataclass(frozen=True)
class WindowSpec:
    window: int  # L
    n_obs_steps: int
    horizon: int
    n_action_steps: int
    diffusion_frames: int = 1

    @property
    def frames(self) -> int:
        return self.window + self.n_obs_steps - 1


class WindowSampler:
    def __init__(self, dataset: Dataset, episode_indices: Sequence[int], spec: WindowSpec, transform: DataTransform,
                 *, soft_label_delta: int = 0, require_labels: bool = True, initial_stage: int = 0,
                 stage_prev_lag: tuple[float, int] = (0.0, 0), skip_missed_actions: bool = False):
        if not episode_indices:
            raise DatasetError(f"{dataset.root}: no episodes to sample from")
        if spec.diffusion_frames < 1 or spec.diffusion_frames > spec.window:
            raise ValueError(f"train.diffusion_frames={spec.diffusion_frames}: expected 1..data.window ({spec.window})")
        lag_p, lag_k = float(stage_prev_lag[0]), int(stage_prev_lag[1])
        if not 0.0 <= lag_p <= 1.0 or lag_k < 0 or (lag_p > 0 and lag_k < 1):
            raise ValueError(f"train.stage_prev_lag_prob={lag_p}, train.stage_prev_lag_frames={lag_k}: expected a "
                             f"probability in [0, 1] and, when it is above 0, at least 1 frame")
        self.stage_prev_lag = (lag_p, lag_k)
        self.dataset, self.spec, self.transform = dataset, spec, transform
        self.cameras = list(dataset.cameras)
        self.num_stages = dataset.num_stages
        self.initial_stage = initial_stage
        self._episodes, self._proprio, self._action, self._q = [], [], [], []
        self.skip_missed_actions = bool(skip_missed_actions)
        self._weight = []
        # absolute frame: actions normalised once per episode; relative: kept as stored and converted per
        # chunk in get() (each chunk has its own reference pose)
        self._per_chunk = transform.action_frame != "absolute"
        self._action_dim = len(transform.action.low)
        index = []
        for j, i in enumerate(episode_indices):
            ep = dataset.load_episode(int(i))
            self._episodes.append(ep)
            self._proprio.append(transform.proprio_in(ep.proprio))
            self._action.append(np.asarray(ep.action, np.float32) if self._per_chunk else transform.action_in(ep.action))
            if self.skip_missed_actions:
                self._weight.append(ep.action_weights())
            labels = dataset.read_labels(int(i))
            if labels is None or np.any(labels.stage < 0):
                if require_labels:
                    raise DatasetError(f"{dataset.root} episode {ep.episode_id}: key 'stage' is missing or has "
                                       f"unlabeled frames (-1); label it first (python -m sage_jax.label)")
                q = np.full((ep.length, self.num_stages), 1.0 / self.num_stages, np.float32)
            else:
                q = soft_labels(labels.stage, self.num_stages, soft_label_delta)
            self._q.append(q)
            last_end = min(ep.length - 1, ep.length - spec.horizon + spec.n_action_steps + spec.n_obs_steps - 2)
            for t in range(0, max(last_end, 0) + 1):
                index.append((j, t))
        self.index = np.asarray(index, np.int64)

    def __len__(self) -> int:
        return len(self.index)

    def sample_indices(self, seed: int, step: int, batch_size: int) -> np.ndarray:
        rng = np.random.default_rng([seed, step])
        return rng.integers(0, len(self.index), batch_size)

    def sample_lags(self, seed: int, step: int, batch_size: int) -> np.ndarray:
        """Per row, how many extra frames back the previous-stage input is taken from (0 = q_{t-1})."""
        p, k = self.stage_prev_lag
        if p <= 0:
            return np.zeros(batch_size, np.int64)
        rng = np.random.default_rng([seed, step, 1])
        return np.where(rng.random(batch_size) < p, rng.integers(1, k + 1, batch_size), 0)

    def get(self, rows: np.ndarray, lags: np.ndarray | None = None) -> dict:
        s = self.spec
        n = len(rows)
        images = {c: np.empty((n, s.frames) + tuple(self.dataset.cameras[c]), np.uint8) for c in self.cameras}
        proprio = np.empty((n, s.frames, self._proprio[0].shape[-1]), np.float32)
        action = np.empty((n, s.diffusion_frames, s.horizon, self._action_dim), np.float32)
        q = np.empty((n, s.window, self.num_stages), np.float32)
        q_prev = np.empty((n, self.num_stages), np.float32)
        weight = np.empty((n, s.diffusion_frames, s.horizon), np.float32) if self.skip_missed_actions else None
        for b, r in enumerate(rows):
            j, t = self.index[r]
            ep, T = self._episodes[j], self._episodes[j].length
            frame_idx = np.clip(np.arange(t - s.frames + 1, t + 1), 0, T - 1)
            for c in self.cameras:
                images[c][b] = ep.rgb[c][frame_idx]
            proprio[b] = self._proprio[j][frame_idx]
            win = np.arange(t - s.window + 1, t + 1)
            q[b] = self._q[j][np.clip(win, 0, T - 1)]
            first = win[0] - 1 - (int(lags[b]) if lags is not None else 0)
            if first < 0:
                q_prev[b] = np.eye(self.num_stages, dtype=np.float32)[self.initial_stage]
            else:
                q_prev[b] = self._q[j][first]
            for k, frame in enumerate(win[-s.diffusion_frames:]):
                rows_k = chunk_frames(frame, s.n_obs_steps, s.horizon, T)
                chunk = self._action[j][rows_k]
                if self._per_chunk:  # the chunk's targets in the frame of the TCP pose observed at `frame`
                    chunk = self.transform.action_in(chunk, ep.proprio[max(frame, 0)])
                action[b, k] = chunk
                if weight is not None:
                    weight[b, k] = self._weight[j][rows_k]
        out = {"images": images, "proprio": proprio, "action": action, "stage": q, "stage_prev": q_prev}
        if weight is not None:
            out["action_weight"] = weight
        return out

    def batch(self, seed: int, step: int, batch_size: int, shard: tuple[int, int] = (0, 1)) -> dict:
        """The batch of ``step``; ``shard=(i, n)`` returns the i-th of n equal slices (one per host)."""
        rows = self.sample_indices(seed, step, batch_size)
        lags = self.sample_lags(seed, step, batch_size)
        i, n = shard
        per = batch_size // n
        return self.get(rows[i * per:(i + 1) * per], lags[i * per:(i + 1) * per])


class Prefetcher:
    """Builds the batches of upcoming steps in a background thread."""

    def __init__(self, sampler: WindowSampler, seed: int, start_step: int, batch_size: int,
                 shard: tuple[int, int] = (0, 1), depth: int = 2):
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()

        def work():
            step = start_step
            while not self._stop.is_set():
                try:
                    item = (step, sampler.batch(seed, step, batch_size, shard))
                except Exception as e:  # surfaced in the consumer
                    item = (step, e)
                while not self._stop.is_set():
                    try:
                        self._queue.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                step += 1

        self._thread = threading.Thread(target=work, daemon=True, name="batch-prefetch")
        self._thread.start()

    def next(self, step: int) -> dict:
        got, batch = self._queue.get()
        if isinstance(batch, Exception):
            raise batch
        assert got == step, f"prefetcher out of sync: expected step {step}, got {got}"
        return batch

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
