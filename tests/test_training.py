"""Training launcher: resume equals an uninterrupted run, a second run of the same seed repeats its
weights to the bit, data parallel over 2 devices and over 2 jax.distributed processes equals 1, NaN guard,
config typos rejected."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
TRAIN = [sys.executable, "-m", "sage_jax.train", "--config", str(ROOT / "configs" / "tiny.py")]
SMALL = ["--config.train.steps=6", "--config.train.log_every=1", "--config.train.checkpoint_every=3",
         "--config.train.eval_episodes=0", "--config.model.unet.down_dims=(16,32,64)",
         "--config.model.vision.widths=(8,16)", "--config.train.batch_size=8"]


def run(args, env_extra=None, check=True, timeout=600):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", **(env_extra or {})}
    out = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    if check and out.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed ({out.returncode}):\n{out.stderr[-4000:]}")
    return out


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, synthetic_dataset):
    """One uninterrupted 6-step run of SMALL: the reference of the resume, EMA and data-parallel tests."""
    workdir = tmp_path_factory.mktemp("uninterrupted") / "run"
    run(TRAIN + ["--workdir", str(workdir), f"--config.dataset={synthetic_dataset.root}"] + SMALL)
    return workdir


def losses(workdir):
    rows = [json.loads(line) for line in (Path(workdir) / "metrics.jsonl").read_text().splitlines()]
    return {r["step"]: r["loss"] for r in rows}


def test_resume_continues_and_matches_uninterrupted(tmp_path, synthetic_dataset, uninterrupted):
    data = f"--config.dataset={synthetic_dataset.root}"
    run(TRAIN + ["--workdir", str(tmp_path / "b"), data, "--config.train.max_steps_this_run=3"] + SMALL)
    first = losses(tmp_path / "b")
    assert max(first) == 3 and (tmp_path / "b" / "checkpoints" / "3").is_dir()
    run(TRAIN + ["--workdir", str(tmp_path / "b"), data, "--config.train.max_steps_this_run=3"] + SMALL)
    full, resumed = losses(uninterrupted), losses(tmp_path / "b")
    assert sorted(resumed) == list(range(1, 7))
    np.testing.assert_allclose([resumed[s] for s in range(4, 7)], [full[s] for s in range(4, 7)], rtol=1e-6)
    rows = [json.loads(line) for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert all(50 < r["host_rss_mb"] < 64_000 for r in rows)  # the process's resident size, logged each time
    cfg = json.loads((tmp_path / "b" / "config.json").read_text())
    assert cfg["train"]["steps"] == 6 and cfg["dataset"] == str(synthetic_dataset.root)
    # A changed architecture in the same workdir is refused, naming the key.
    out = run(TRAIN + ["--workdir", str(tmp_path / "b"), data, "--config.model.state.hidden_dim=8"] + SMALL, check=False)
    assert out.returncode != 0 and "model.state.hidden_dim" in out.stderr


def test_without_ema_the_checkpoint_acts_with_the_trained_weights_and_resumes(tmp_path, synthetic_dataset,
                                                                               uninterrupted):
    """train.ema=False: the train state keeps no EMA copy, the checkpoint's params are the trained weights
    themselves (with the EMA they differ), a stopped run resumes, and the setting cannot change mid-run."""
    import jax

    from sage_jax.training.checkpoint import Checkpointer
    data = f"--config.dataset={synthetic_dataset.root}"

    def saved(workdir):
        ckpt = Checkpointer(workdir / "checkpoints", read_only=True)
        return ckpt.restore_as_saved(6, "params"), ckpt.restore_as_saved(6, "train_state")

    def max_difference(a, b):
        return max(float(np.abs(np.asarray(x) - np.asarray(y)).max()) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    no_ema = ["--config.train.ema=False", "--config.train.max_steps_this_run=3"]
    run(TRAIN + ["--workdir", str(tmp_path / "n"), data] + no_ema + SMALL)
    run(TRAIN + ["--workdir", str(tmp_path / "n"), data] + no_ema + SMALL)
    assert sorted(losses(tmp_path / "n")) == list(range(1, 7))
    params, state = saved(tmp_path / "n")
    assert "ema_params" not in state
    assert max_difference(params, state["params"]) == 0.0
    params, state = saved(uninterrupted)  # train.ema=True, the default
    assert max_difference(params, state["ema_params"]) == 0.0 and max_difference(params, state["params"]) > 0.0
    out = run(TRAIN + ["--workdir", str(tmp_path / "n"), data, "--config.train.steps=9"] + SMALL[1:], check=False)
    assert out.returncode != 0 and "train.ema" in out.stderr


def test_the_same_config_and_seed_train_the_same_weights_to_the_bit(tmp_path, synthetic_dataset, uninterrupted):
    """A second training of the same dataset, config and seed repeats every weight exactly, which is what
    lets a retrained run stand for another (launch/same_weights.py says so); two steps of one run differ."""
    run(TRAIN + ["--workdir", str(tmp_path / "again"), f"--config.dataset={synthetic_dataset.root}"] + SMALL)
    tool = [sys.executable, str(ROOT / "launch" / "same_weights.py")]
    out = run(tool + ["--a", str(uninterrupted), "--b", str(tmp_path / "again"), "--out", str(tmp_path / "same.json")])
    same = json.loads((tmp_path / "same.json").read_text())
    assert same["identical"] and same["bitwise_equal_arrays"] == same["arrays"] > 10 and "identical" in out.stdout
    out = run(tool + ["--a", str(uninterrupted), "--step_a=3", "--b", str(uninterrupted), "--out", str(tmp_path / "d.json")])
    diff = json.loads((tmp_path / "d.json").read_text())
    assert diff["same_model"] and not diff["identical"] and diff["max_abs_difference"] > 0 and "different" in out.stdout
    out = run(tool + ["--a", str(tmp_path / "missing"), "--b", str(uninterrupted)], check=False)
    assert out.returncode != 0 and f"--a={tmp_path / 'missing'}" in out.stderr
    sys.path.insert(0, str(ROOT / "launch"))
    import same_weights
    other = same_weights.compare({"w": np.zeros((2, 3))}, {"w": np.zeros((3, 2)), "b": np.zeros(2)})
    assert not other["same_model"] and other["only_in_b"] == ["b"] and other["shape_or_dtype_differs"] == ["w"]


def test_two_host_devices_give_the_same_loss(tmp_path, synthetic_dataset, uninterrupted):
    data = f"--config.dataset={synthetic_dataset.root}"
    run(TRAIN + ["--workdir", str(tmp_path / "two"), data] + SMALL,
        env_extra={"XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"})
    one, two = losses(uninterrupted), losses(tmp_path / "two")
    np.testing.assert_allclose([two[s] for s in sorted(one)], [one[s] for s in sorted(one)], rtol=2e-4, atol=1e-5)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_distributed_processes_give_the_same_loss(tmp_path, synthetic_dataset, uninterrupted):
    data = f"--config.dataset={synthetic_dataset.root}"
    port = free_port()
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    procs = [subprocess.Popen(TRAIN + ["--workdir", str(tmp_path / "multi"), data,
                                       f"--coordinator_address=127.0.0.1:{port}", "--num_processes=2",
                                       f"--process_id={i}"] + SMALL,
                              cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-4000:]
    single, multi = losses(uninterrupted), losses(tmp_path / "multi")
    np.testing.assert_allclose([multi[s] for s in sorted(single)], [single[s] for s in sorted(single)],
                               rtol=2e-4, atol=1e-5)


def test_config_typo_is_rejected(tmp_path, synthetic_dataset):
    out = run(TRAIN + ["--workdir", str(tmp_path / "w"), f"--config.dataset={synthetic_dataset.root}",
                       "--config.train.stpes=5"], check=False)
    assert out.returncode != 0 and "stpes" in out.stderr


def test_bad_sampling_settings_in_the_config_are_rejected_before_training(synthetic_dataset):
    from configs_loader import load_config
    from sage_jax.training.builder import model_spec_from_config

    model_spec_from_config(load_config("tiny.py"), synthetic_dataset)  # the defaults pass
    for key, value in (("guidance_min_noise", 1.0), ("guidance_scale", -1.0), ("inference_steps", 0)):
        config = load_config("tiny.py")
        config.diffusion[key] = value
        with pytest.raises(ValueError, match=rf"diffusion\.{key}: {value}, expected"):
            model_spec_from_config(config, synthetic_dataset)


def test_missing_dataset_is_a_clear_error(tmp_path):
    out = run(TRAIN + ["--workdir", str(tmp_path / "w"), f"--config.dataset={tmp_path / 'nope'}"], check=False)
    assert out.returncode != 0 and "not a sage_jax dataset (no manifest.json)" in out.stderr


def test_nan_guard_stops_and_keeps_last_good_checkpoint(tmp_path, synthetic_dataset, monkeypatch):
    import jax.numpy as jnp

    from configs_loader import load_config
    from sage_jax.training import loop

    real = loop.make_train_step

    def poisoned(*args, **kwargs):
        step_fn = real(*args, **kwargs)

        def wrapped(state, batch, rng):
            new_state, metrics = step_fn(state, batch, rng)
            metrics["loss"] = jnp.where(state.step >= 4, jnp.nan, metrics["loss"])
            return new_state, metrics
        return wrapped

    monkeypatch.setattr(loop, "make_train_step", poisoned)
    config = load_config("tiny.py")
    config.dataset = str(synthetic_dataset.root)
    config.train.steps, config.train.log_every, config.train.checkpoint_every = 8, 1, 2
    config.train.eval_episodes = 0
    with pytest.raises(loop.NonFiniteLossError, match="non-finite training metrics at step 5.*last good checkpoint is step 4"):
        loop.train_and_evaluate(config, tmp_path / "w")
    saved = sorted(int(p.name) for p in (tmp_path / "w" / "checkpoints").iterdir() if p.name.isdigit())
    assert saved == [2, 4]


def test_relative_action_frame_trains_and_the_policy_returns_absolute_targets(tmp_path, synthetic_dataset):
    """data.action_frame=relative: the checkpoint's transform is relative, and Policy turns each chunk back
    into absolute targets with the TCP pose observed with it."""
    import dataclasses

    from sage_jax.data import action_frame
    from sage_jax.policy import Policy
    data = f"--config.dataset={synthetic_dataset.root}"
    run(TRAIN + ["--workdir", str(tmp_path / "rel"), data, "--config.data.action_frame=relative"] + SMALL)
    policy = Policy.load(tmp_path / "rel")
    assert policy.transform.action_frame == "relative"
    ep = synthetic_dataset.load_episode(0)
    observation = {"rgb": {"camera0": np.asarray(ep.rgb["camera0"][3])}, "proprio": np.asarray(ep.proprio[3])}

    def chunk():
        policy.reset()
        policy._calls = 0  # the same sampling noise each time
        return policy.step(observation, sample_chunk=True).action_chunk

    relative = chunk()
    policy.transform = dataclasses.replace(policy.transform, action_frame="absolute")
    as_stored = chunk()  # the same network output, not converted
    np.testing.assert_allclose(relative, action_frame.to_absolute(as_stored, ep.proprio[3]), atol=1e-5)
    assert np.abs(relative[:, :3] - as_stored[:, :3]).max() > 1e-3  # the conversion did something
    out = run(TRAIN + ["--workdir", str(tmp_path / "bad"), data, "--config.data.action_frame=tool"] + SMALL,
              check=False)
    assert out.returncode != 0 and "data.action_frame='tool'" in out.stderr


def test_dataset_shapes_build_the_same_model_spec_as_the_dataset(synthetic_dataset):
    """The benchmarks build the model from `builder.DatasetShapes`; it must give what a dataset gives."""
    from configs_loader import load_config
    from sage_jax.training import builder

    for use_state in (True, False):
        config = load_config("sim_cpu.py", "tiny")
        config.model.use_state = use_state
        ds = synthetic_dataset
        shapes = builder.DatasetShapes(cameras=dict(ds.cameras), proprio_dim=ds.proprio_dim,
                                       action_dim=ds.action_dim, num_stages=ds.num_stages)
        assert builder.model_spec_from_config(config, shapes) == builder.model_spec_from_config(config, ds)
    config.data.crop = 1000
    with pytest.raises(ValueError, match=r"data.crop=1000 .*\(no dataset: DatasetShapes\)"):
        builder.model_spec_from_config(config, shapes)
