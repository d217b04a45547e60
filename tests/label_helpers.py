"""Shared helpers for the labeling tests: a tiny synthetic dataset forked into a workspace."""

from sage_jax.data.synthetic import make_synthetic_dataset
from sage_jax.labeling.workspace import fork


def tiny_workspace(tmp_path, episodes=6, image_size=16):
    make_synthetic_dataset(tmp_path / "source", episodes=episodes, image_size=image_size)
    return fork(tmp_path / "source", tmp_path / "ws")
