"""A synthetic state-ambiguity dataset: proves the core without the simulator.

A white dot (the gripper) starts at a home position and presses K coloured targets in
order, returning home after each press and resting there a few frames. At home the
image and the proprioception are identical whatever the stage, yet the expert's next
action points at a different target in each stage: only the remembered stage resolves
it. Stage k lasts from leaving home towards target k until the frame it touches target
k; the next frame belongs to stage k+1 (the last stage runs to the end).
"""

from __future__ import annotations

import numpy as np

from sage_jax.data.dataset import Dataset, Labels

COLOURS = np.array([[230, 200, 40], [230, 90, 170], [60, 110, 230], [60, 200, 90]], np.uint8)
BACKGROUND = 70
DOT = 255


def _targets(num_stages: int) -> np.ndarray:
    xs = np.linspace(0.2, 0.8, num_stages)
    return np.stack([xs, np.full(num_stages, 0.22)], -1)


HOME = np.array([0.5, 0.8])


def render(pos, targets, image_size: int) -> np.ndarray:
    s = image_size
    img = np.full((s, s, 3), BACKGROUND, np.uint8)
    r = max(1, s // 16)
    for k, (tx, ty) in enumerate(targets):
        cx, cy = int(round(tx * (s - 1))), int(round(ty * (s - 1)))
        img[max(0, cy - r):cy + r + 1, max(0, cx - r):cx + r + 1] = COLOURS[k % len(COLOURS)]
    cx, cy = int(round(pos[0] * (s - 1))), int(round(pos[1] * (s - 1)))
    d = max(1, s // 32)
    img[max(0, cy - d):cy + d + 1, max(0, cx - d):cx + d + 1] = DOT
    return img


def expert_episode(rng: np.random.Generator, num_stages: int = 3, image_size: int = 32):
    """One episode: (images [T,S,S,3], proprio [T,7], action [T,7], stage [T], ambiguous [T] bool)."""
    targets = _targets(num_stages)
    speed = rng.uniform(0.09, 0.12)
    positions, stages, ambiguous = [], [], []
    pos = HOME.copy()
    home_count = 0

    def emit(stage, at_home):
        nonlocal home_count
        home_count = home_count + 1 if at_home else 0
        positions.append(pos.copy())
        stages.append(stage)
        ambiguous.append(at_home and home_count >= 2)

    for _ in range(int(rng.integers(3, 6))):  # rest at home before starting
        emit(0, True)
    for k in range(num_stages):
        last = k == num_stages - 1
        legs = (targets[k],) if last else (targets[k], HOME)
        for dest in legs:
            going_home = dest is HOME
            while True:
                delta = dest - pos
                dist = np.linalg.norm(delta)
                pos = dest.copy() if dist <= speed else pos + delta / dist * speed
                emit(k + 1 if going_home else k, bool(np.allclose(pos, HOME)))
                if np.allclose(pos, dest):
                    break
            if going_home:
                for _ in range(int(rng.integers(3, 6))):  # rest at home: the ambiguous moments
                    emit(k + 1, True)
        if last:
            for _ in range(int(rng.integers(2, 4))):  # hold the last target: task done
                emit(k, False)
    positions = np.asarray(positions)
    T = len(positions)
    images = np.stack([render(p, targets, image_size) for p in positions])
    proprio = np.zeros((T, 7), np.float32)
    proprio[:, :2] = positions
    proprio[:, 2] = 0.1
    proprio[:, 6] = 0.05
    action = np.empty_like(proprio)
    action[:-1] = proprio[1:]
    action[-1] = proprio[-1]
    return images, proprio, action, np.asarray(stages, np.int32), np.asarray(ambiguous, bool)


def make_synthetic_dataset(out, *, episodes: int = 40, num_stages: int = 3, image_size: int = 32,
                           seed: int = 0) -> Dataset:
    """Write (or extend up to ``episodes``) the synthetic ambiguity dataset at ``out``."""
    ds = Dataset.create(out, task="synthetic_ambiguity", fps=10.0,
                        stage_names=[f"press_{i}" for i in range(num_stages)],
                        cameras={"camera0": (image_size, image_size)}, exist_ok=True,
                        metadata={"generator": "sage_jax.data.synthetic", "seed": seed})
    for i in range(len(ds), episodes):
        rng = np.random.default_rng([seed, i])
        images, proprio, action, stage, ambiguous = expert_episode(rng, num_stages, image_size)
        ds.append_episode(rgb={"camera0": images}, proprio=proprio, action=action,
                          labels=Labels.from_stages(stage, "sim"),
                          info={"seed": [seed, i], "ambiguous": ambiguous.tolist()})
    return ds
