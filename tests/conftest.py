"""Test setup: CPU only, offscreen MuJoCo, shared tiny datasets."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import atexit  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402

# One XLA compilation cache for the session, inherited by the subprocesses the tests start: the CLI
# tests run `python -m sage_jax.train` etc. several times with the same config, and each process would
# otherwise compile the same programs again (63 s -> 16 s for a 6-step tiny run). It lives and dies
# with the session, so no test reads an executable that another session compiled.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="sage_jax_test_xla_cache_")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory):
    from sage_jax.data.synthetic import make_synthetic_dataset
    return make_synthetic_dataset(tmp_path_factory.mktemp("synthetic") / "ds", episodes=24, image_size=32, seed=0)


def _train(workdir, dataset, **overrides):
    import json

    from configs_loader import load_config
    from sage_jax.training.loop import train_and_evaluate
    config = load_config("tiny.py")
    config.dataset = str(dataset.root)
    for key, value in overrides.items():
        node = config
        parts = key.split(".")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = value
    result = train_and_evaluate(config, workdir)
    if not result["finished"]:  # e.g. a SIGTERM to the session reached the loop's handler, which saves and returns
        raise RuntimeError(f"{workdir}: the fixture's training stopped at step {result['step']} of "
                           f"{config.train.steps}; a test on this model would fail for that alone")
    from sage_jax.training.checkpoint import Checkpointer
    ckpt = Checkpointer(workdir / "checkpoints", read_only=True)
    assets = ckpt.restore_assets(ckpt.latest_step())
    (workdir / "val_episodes.json").write_text(json.dumps(assets["dataset"]["val_episodes"]))
    return workdir


AMBIGUITY_STEPS = 1200  # ~1000 steps are needed before the denoiser follows the stage
# SAGE's steps are made cheaper, for the suite's longest setup (19 minutes for the two models in the CI log
# of 2026-12-21): the encoder learns from the last 2 frames of each window (as configs/sim_cpu.py), and 3 of
# the window's 6 frames train the denoiser. That is 0.26 s a step here against 0.59 s with every frame in
# both; at 1200 such steps test_ambiguity's SAGE chunk error was 0.66 of the mode spread (bound 0.7), so the
# fixture takes 1600.
CHEAPER_SAGE = {"train.vision_grad_frames": 2, "train.diffusion_frames": 3, "train.steps": 1600}


@pytest.fixture(scope="session")
def trained_sage(tmp_path_factory, synthetic_dataset):
    """A tiny SAGE trained on the synthetic ambiguity data (shared by the tests that need a checkpoint)."""
    return _train(tmp_path_factory.mktemp("sage"), synthetic_dataset, **{"train.eval_episodes": 0, **CHEAPER_SAGE})


@pytest.fixture(scope="session")
def trained_dp(tmp_path_factory, synthetic_dataset):
    return _train(tmp_path_factory.mktemp("dp"), synthetic_dataset, **{"train.steps": AMBIGUITY_STEPS,
                                                                      "model.use_state": False,
                                                                      "train.eval_episodes": 0})
