"""Test setup: CPU only, offscreen MuJoCo, shared tiny datasets, the trained-model fixtures' runs in the
background."""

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

# The trained-model fixtures' runs (below) live in one directory of the session, shared by its pytest-xdist
# workers, which inherit it as they inherit the cache.
if "SAGE_TEST_MODELS_DIR" not in os.environ:
    _models = tempfile.mkdtemp(prefix="sage_jax_test_models_")
    atexit.register(shutil.rmtree, _models, ignore_errors=True)
    os.environ["SAGE_TEST_MODELS_DIR"] = _models

import numpy as np  # noqa: E402
import pytest  # noqa: E402

SYNTHETIC = {"episodes": 24, "image_size": 32, "seed": 0}


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory):
    from sage_jax.data.synthetic import make_synthetic_dataset
    return make_synthetic_dataset(tmp_path_factory.mktemp("synthetic") / "ds", **SYNTHETIC)


def _finish(workdir):
    """Checks that the run in ``workdir`` reached its config's train.steps (its last checkpoint: the loop saves
    the step it stops at) and writes its held-out episodes to val_episodes.json."""
    import json

    from sage_jax.training.checkpoint import Checkpointer
    steps = json.loads((workdir / "config.json").read_text())["train"]["steps"]
    ckpt = Checkpointer(workdir / "checkpoints", read_only=True)
    step = ckpt.latest_step() or 0
    if step < steps:  # e.g. a SIGTERM to the session reached the loop's handler, which saves and returns
        raise RuntimeError(f"{workdir}: the fixture's training stopped at step {step} of "
                           f"{steps}; a test on this model would fail for that alone")
    assets = ckpt.restore_assets(step)
    (workdir / "val_episodes.json").write_text(json.dumps(assets["dataset"]["val_episodes"]))
    return workdir


def _train(workdir, dataset, **overrides):
    """Trains the tiny config with ``overrides`` (dotted keys) in this process: for short runs, whose time is
    mostly compiling (at the suite's optimisation level, below)."""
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
    train_and_evaluate(config, workdir)
    return _finish(workdir)


# launch/test.sh compiles the suite's programs with XLA_FLAGS=--xla_backend_optimization_level=0: most of its
# tests run a program a few times, so compiling is most of their time, and level 0 compiles in about half the
# time (a 6-step tiny run: 31 s against 56 s here). Its programs also run slower (the tiny SAGE step: 2.5 against
# 5.6 steps/s), so the fixtures' long trainings run in a subprocess at XLA's default level.
_OPT_LEVEL_FLAG = "--xla_backend_optimization_level"


def _start_training(workdir, dataset, overrides) -> None:
    """Starts `python -m sage_jax.train` on the tiny config with ``overrides`` in the background, at XLA's
    default optimisation level whatever level XLA_FLAGS sets for the suite; its log and exit status go
    to ``workdir``.log and ``workdir``.rc. It is stopped if this process exits first (`_run_detached`)."""
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ)
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split() if not f.startswith(_OPT_LEVEL_FLAG))
    args = [sys.executable, "-m", "sage_jax.train", "--config", str(root / "configs" / "tiny.py"),
            "--workdir", str(workdir), f"--config.dataset={dataset.root}"]
    args += [f"--config.{key}={value}" for key, value in overrides.items()]
    workdir = Path(workdir)
    _run_detached(args, Path(f"{workdir}.log"), Path(f"{workdir}.rc"), cwd=root, env=env)


# `_run_detached`'s shell: runs the command with its output in $1 and, once it ends, its exit status in $2. A
# watchdog beside it stops the whole run when the process that started it is gone, even when that process was
# SIGKILLed (an xdist worker killed by a time-out, and no atexit ran): the shell is then re-parented, so its
# parent pid in /proc changes, which holds even while the dead parent is an unreaped zombie. The watchdog
# writes "killed" to $2, so that processes waiting on the run fail at once, naming the reason in $1.
_DETACHED_SCRIPT = r"""log=$1; rc=$2; shift 2; parent=$PPID
if [ -r /proc/$$/stat ]; then
  ( while [ "$(cut -d' ' -f4 /proc/$$/stat)" = "$parent" ]; do sleep 1; done
    echo "[conftest] process $parent, which started this run, exited; the run is stopped" >> "$log"
    echo killed > "$rc.part" && mv "$rc.part" "$rc"; kill -KILL 0 ) &
  watchdog=$!
fi
"$@" > "$log" 2>&1; status=$?
[ -n "${watchdog:-}" ] && kill "$watchdog" 2>/dev/null
echo $status > "$rc.part" && mv "$rc.part" "$rc"
"""


def _run_detached(args, log, rc, *, cwd=None, env=None):
    """Starts ``args`` in a session of its own with its output in ``log`` and its exit status (or "killed")
    written to ``rc`` when it ends. It is stopped when this process exits, normally (atexit) or not (the
    watchdog of `_DETACHED_SCRIPT`). Returns the Popen of its shell."""
    import subprocess
    proc = subprocess.Popen(["sh", "-c", _DETACHED_SCRIPT, "sh", str(log), str(rc)] + list(args), cwd=cwd, env=env,
                            start_new_session=True)
    atexit.register(_stop, proc)
    return proc


def _stop(proc) -> None:
    import signal
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _wait_for_training(workdir, timeout_s: float = 3600.0):
    """Waits for `_start_training`'s run and returns its workdir (`_finish`ed); a failed run raises with its log."""
    import time
    from pathlib import Path

    workdir = Path(workdir)
    rc = Path(f"{workdir}.rc")
    deadline = time.monotonic() + timeout_s
    while not rc.exists():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{workdir}: the fixture's training did not end within {timeout_s:.0f} s "
                               f"(log: {workdir}.log)")
        time.sleep(1.0)
    status = rc.read_text().strip()
    if status != "0":
        log = Path(f"{workdir}.log").read_text()[-4000:]
        how = "was stopped" if status == "killed" else f"exited with {status}"
        raise RuntimeError(f"{workdir}: the fixture's `python -m sage_jax.train` {how}:\n{log}")
    return _finish(workdir)


def _train_long(workdir, dataset, **overrides):
    """`_train` for runs of hundreds of steps: in a subprocess at XLA's default optimisation level."""
    _start_training(workdir, dataset, overrides)
    return _wait_for_training(workdir)


AMBIGUITY_STEPS = 1200  # ~1000 steps are needed before the denoiser follows the stage
# SAGE's steps are made cheaper, for the suite's longest setup (19 minutes for the two models in the CI log
# of 2026-12-21): the encoder learns from the last 2 frames of each window (as configs/sim_cpu.py), and 3 of
# the window's 6 frames train the denoiser. That is 0.26 s a step here against 0.59 s with every frame in
# both; at 1200 such steps test_ambiguity's SAGE chunk error was 0.66 of the mode spread (bound 0.7), so the
# fixture takes 1600.
CHEAPER_SAGE = {"train.vision_grad_frames": 2, "train.diffusion_frames": 3, "train.steps": 1600}


# The two trained models of the session: their runs start in the background as soon as a pytest process
# has collected a test that needs one (`pytest_collection_modifyitems`), so that they train beside the other
# tests, and the fixtures wait for them. The first process to start them (an xdist worker, or pytest itself)
# also writes their copy of the synthetic dataset (SYNTHETIC: the same episodes as `synthetic_dataset`'s).
TRAINED_MODELS = {
    "trained_sage": {"train.eval_episodes": 0, **CHEAPER_SAGE},
    "trained_dp": {"train.steps": AMBIGUITY_STEPS, "model.use_state": False, "train.eval_episodes": 0},
}


def _models_dir():
    from pathlib import Path
    return Path(os.environ["SAGE_TEST_MODELS_DIR"])


def _start_trained_models() -> None:
    """Starts both runs, unless a process of this session already has."""
    try:
        os.close(os.open(_models_dir() / "started", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return
    from sage_jax.data.synthetic import make_synthetic_dataset
    dataset = make_synthetic_dataset(_models_dir() / "synthetic", **SYNTHETIC)
    for name, overrides in TRAINED_MODELS.items():
        _start_training(_models_dir() / name, dataset, overrides)


@pytest.hookimpl(trylast=True)  # after -m / -k have deselected theirs
def pytest_collection_modifyitems(session, config, items):
    if config.option.collectonly:  # --collect-only runs no test, so it needs no model
        return
    if any(name in TRAINED_MODELS for item in items for name in getattr(item, "fixturenames", ())):
        _start_trained_models()


def _trained(name):
    _start_trained_models()  # started at collection, unless the fixture was requested some other way
    return _wait_for_training(_models_dir() / name)


@pytest.fixture(scope="session")
def trained_sage():
    """A tiny SAGE trained on the synthetic ambiguity data (shared by the tests that need a checkpoint)."""
    return _trained("trained_sage")


@pytest.fixture(scope="session")
def trained_dp():
    """The Diffusion Policy baseline (model.use_state=False) trained on the same data."""
    return _trained("trained_dp")


class SortBlocksScene:
    """A 32-pixel sort_blocks scene for the expert's tests: `expert` resets it, `run` plays the expert."""

    def __init__(self):
        from sage_jax.sim import make_env

        self.env = make_env("sort_blocks", image_size=32)

    def expert(self, seed: int, **rates):
        """The scene reset with ``seed`` and its scripted expert with those rates set (``aim_detour=1.0``, ...)."""
        from sage_jax.sim import make_expert

        self.env.reset(seed=seed)
        expert = make_expert(self.env, seed=seed)
        for name, rate in rates.items():
            if not hasattr(expert, name):
                raise AttributeError(f"the sort_blocks expert has no rate {name!r}")
            setattr(expert, name, rate)
        return expert

    def run(self, expert, record, tag: str, steps: int = 800):
        """Step ``expert`` until the task is done, executing its actions with their detour offsets, and keep
        ``record(action, executed)`` of every step. The four placements must be made; each grasp must have one
        ``tag`` segment begun before its close, and each close must hold its block at once (within 2 steps),
        coming down on it (within 12 mm). Returns the records, those segments' start steps and the closes'
        steps."""
        env = self.env
        rows = []
        for _ in range(steps):
            a = expert.act()
            executed = a.copy()
            executed[:3] += expert.executed_offset
            rows.append(record(a, executed))
            if env.step(executed).done:
                break
        assert env.task.completed == 4 and not env.task.failed
        starts = [s for t, s in expert.events if t == tag]
        closes = [s for t, s in expert.events if t == "grasp"]
        assert len(starts) == len(closes) == 4 and all(s < c for s, c in zip(starts, closes))
        held = [c for c in env.grasp_checks if c["held"] is not None]
        assert len(held) == 4 and all(c["step"] - close <= 2 for c, close in zip(held, closes))
        assert all(np.linalg.norm(c["offset_mm"][:2]) < 12 for c in held)
        return rows, starts, closes


@pytest.fixture
def sort_blocks_scene():
    """A `SortBlocksScene`, closed after the test."""
    scene = SortBlocksScene()
    yield scene
    scene.env.close()
