"""``train_and_evaluate(config, workdir)``: the training job behind ``python -m sage_jax.train``.

Rerunning the same command continues from the last checkpoint in ``workdir``.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from absl import logging

from sage_jax.data.dataset import Dataset
from sage_jax.data.sampler import Prefetcher, WindowSampler, WindowSpec
from sage_jax.data.transforms import DataTransform
from sage_jax.labeling.soft_labels import delta_frames
from sage_jax.models import diffusion
from sage_jax.models.sage import SAGE, init_params
from sage_jax.training import builder, host_memory, sharding
from sage_jax.training.checkpoint import Checkpointer, abstract_like
from sage_jax.training.metrics import MetricWriter, Progress
from sage_jax.training.optimizer import learning_rate_schedule, make_optimizer
from sage_jax.training.state import create_train_state
from sage_jax.training.step import make_train_step

# Config keys that may change between a run and its resumption (everything else must match).
RESUMABLE_CHANGES = ("train.steps", "train.log_every", "train.checkpoint_every", "train.keep_checkpoints",
                     "train.max_steps_this_run", "train.tensorboard", "train.prefetch", "train.eval_episodes",
                     "model.vision.remat", "diffusion.inference_steps", "diffusion.guidance_scale", "diffusion.sampler",
                     "diffusion.guidance_min_noise")

# Config keys added after runs were made, with the value those runs had (so they still resume).
ADDED_KEYS = {"data.action_frame": "absolute", "model.matmul_dtype": "float32", "model.vision.remat": False,
              "train.ema": True, "train.stage_prev_lag_prob": 0.0, "train.stage_prev_lag_frames": 5,
              "train.vision_grad_frames": 0, "train.skip_missed_actions": False,
              "diffusion.guidance_min_noise": 0.0}


class NonFiniteLossError(RuntimeError):
    pass


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _check_resumed_config(workdir: Path, config_json: dict) -> None:
    path = workdir / "config.json"
    if not path.exists():
        return
    old = _flatten(json.loads(path.read_text()))
    new = _flatten(config_json)
    old = {**ADDED_KEYS, **old}  # a workdir written before a key existed ran with its default
    changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k) and k not in RESUMABLE_CHANGES)
    if changed:
        detail = "; ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in changed[:8])
        raise ValueError(f"{path}: this workdir was trained with a different config ({detail}). "
                         f"Use a new --workdir, or the same config to resume.")


def _config_to_json(config) -> dict:
    return json.loads(config.to_json_best_effort())


def build_assets(config, dataset: Dataset, transform: DataTransform, model_spec, train_eps, val_eps) -> dict:
    return {
        "format": "sage_jax.checkpoint/1",
        "config": _config_to_json(config),
        "model_spec": builder.model_spec_to_json(model_spec),
        "policy_spec": builder.policy_spec_from(config, dataset).to_json(),
        "transform": transform.to_json(),
        "dataset": {"path": str(Path(dataset.root).absolute()), "episodes": len(dataset),
                    "train_episodes": train_eps, "val_episodes": val_eps},
    }


def train_and_evaluate(config, workdir) -> dict:
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    is_chief = jax.process_index() == 0
    if not config.dataset:
        raise ValueError("--config.dataset is empty: give the path of a dataset directory "
                         "(made by python -m sage_jax.collect, or sage_jax.data.synthetic)")
    config_json = _config_to_json(config)
    _check_resumed_config(workdir, config_json)
    if is_chief:
        (workdir / "config.json").write_text(json.dumps(config_json, indent=1) + "\n")

    dataset = Dataset.open(config.dataset)
    train_eps, val_eps = builder.run_episodes(dataset, config)
    ckpt = Checkpointer(workdir / "checkpoints", keep=int(config.train.keep_checkpoints))
    latest = ckpt.latest_step()
    if latest is not None:  # keep the normaliser of the run being resumed
        transform = DataTransform.from_json(ckpt.restore_assets(latest)["transform"])
    else:
        transform = DataTransform.fit(dataset, train_eps, str(config.data.rotation), str(config.data.action_frame),
                                      (int(config.model.n_obs_steps), int(config.model.horizon)))
    model_spec = builder.model_spec_from_config(config, dataset)
    model = SAGE(model_spec)
    schedule = diffusion.make_schedule(int(config.diffusion.train_timesteps), str(config.diffusion.beta_schedule))
    loss_cfg = builder.loss_config_from(config)
    window = int(config.data.window) if model_spec.use_state else 1
    wspec = WindowSpec(window, model_spec.n_obs_steps, model_spec.horizon, int(config.model.n_action_steps),
                       min(int(config.train.diffusion_frames), window))
    sampler = WindowSampler(dataset, train_eps, wspec, transform,
                            soft_label_delta=delta_frames(float(config.data.soft_label_delta_s), dataset.fps),
                            require_labels=model_spec.use_state, initial_stage=int(config.data.initial_stage),
                            stage_prev_lag=(float(config.train.stage_prev_lag_prob),
                                            int(config.train.stage_prev_lag_frames)),
                            skip_missed_actions=bool(config.train.skip_missed_actions))
    assets = build_assets(config, dataset, transform, model_spec, train_eps, val_eps)

    batch_size = int(config.train.batch_size)
    sharding.check_batch_size(batch_size)
    mesh = sharding.make_data_mesh()
    repl = sharding.replicated(mesh)
    tx = make_optimizer(config.train)
    crop = int(config.data.crop)
    image_shapes = {c: ((crop, crop, 3) if crop else tuple(dataset.cameras[c])) for c in model_spec.cameras}

    def init_state(rng):
        return create_train_state(init_params(model, rng, image_shapes), tx, ema=bool(config.train.ema))

    rng = jax.random.PRNGKey(int(config.seed))
    init_rng, train_rng = jax.random.split(rng)
    abstract_state = jax.eval_shape(init_state, init_rng)
    state_sharding = jax.tree.map(lambda _: repl, abstract_state)
    target = jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), abstract_state,
                          state_sharding)
    n_params = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(abstract_state.params))
    logging.info("model: %s parameters; %d train / %d held-out episodes; %d windows; devices %d x %s",
                 f"{n_params:,}", len(train_eps), len(val_eps), len(sampler), jax.device_count(),
                 jax.devices()[0].platform)

    lr_schedule = learning_rate_schedule(config.train)
    step_fn = make_train_step(model, schedule, tx, loss_cfg, lr_schedule)
    train_step = jax.jit(step_fn, in_shardings=(state_sharding, sharding.batch_sharded(mesh), repl),
                         out_shardings=(state_sharding, repl), donate_argnums=(0,))

    total = int(config.train.steps)
    start = 0 if latest is None else int(latest)
    stop_at = total if not config.train.max_steps_this_run else min(total, start + int(config.train.max_steps_this_run))
    shard = (jax.process_index(), jax.process_count())
    prefetch = Prefetcher(sampler, int(config.seed), start, batch_size, shard, depth=int(config.train.prefetch))
    # Compile the train step before the train state exists: the compiler's working memory (about as much
    # as the state itself for dp_reference) is then handed back before the state is made, and the
    # process's peak is that of training.
    try:
        first_batch = sharding.put_batch(prefetch.next(start), mesh) if start < stop_at else None
        if first_batch is not None:
            train_step = train_step.lower(target, first_batch, train_rng).compile()
            host_memory.release_freed_memory()
        if latest is not None:
            state = ckpt.restore_train_state(latest, target)
            logging.info("resumed from %s at step %d", ckpt.directory, latest)
        else:
            state = jax.jit(init_state, out_shardings=state_sharding)(init_rng)
        host_memory.release_freed_memory()
        if int(jax.device_get(state.step)) != start:
            raise ValueError(f"{ckpt.directory}: checkpoint {latest} holds train state step "
                             f"{int(jax.device_get(state.step))}; expected {start}")
    except BaseException:
        prefetch.close()
        raise
    writer = MetricWriter(workdir, tensorboard=bool(config.train.tensorboard), enabled=is_chief)
    progress = Progress(start, stop_at)
    last_saved = latest
    interrupted = {"flag": False}

    def on_signal(signum, frame):  # finish the current step, save, exit
        interrupted["flag"] = True
    old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM,)} if is_chief else {}

    def save(step_now):
        nonlocal last_saved
        if last_saved == step_now:
            return
        ckpt.save(step_now, state, assets)
        last_saved = step_now

    step = start
    pending = None
    try:
        while step < stop_at:
            batch = first_batch if step == start else sharding.put_batch(prefetch.next(step), mesh)
            state, metrics = train_step(state, batch, train_rng)
            step += 1
            log_now = step % int(config.train.log_every) == 0 or step == stop_at
            ckpt_now = step % int(config.train.checkpoint_every) == 0 or step == stop_at
            if log_now or ckpt_now:
                values = jax.device_get(metrics)
                if not all(math.isfinite(float(v)) for v in values.values()):
                    bad = {k: float(v) for k, v in values.items()}
                    raise NonFiniteLossError(
                        f"non-finite training metrics at step {step}: {bad}. Stopped without saving; the last good "
                        f"checkpoint is step {last_saved} in {ckpt.directory}. Lower train.lr or check the data.")
            if log_now:
                rate, eta = progress.update(step)
                writer.write(step, {**values, "steps_per_s": rate if rate == rate else 0.0,
                                    "host_rss_mb": host_memory.rss_mb()})
                if is_chief:
                    logging.info("step %d/%d loss %.4f (state %.4f, diffusion %.4f) %.2f steps/s ETA %s", step,
                                 total, float(values["loss"]), float(values.get("state_loss", 0.0)),
                                 float(values["diffusion_loss"]), rate, Progress.format_eta(eta))
            if ckpt_now:
                save(step)
            if interrupted["flag"]:
                logging.warning("SIGTERM: saving step %d and stopping; rerun the same command to continue", step)
                save(step)
                break
    except KeyboardInterrupt:
        logging.warning("interrupted: saving step %d; rerun the same command to continue", step)
        save(step)
        raise
    finally:
        prefetch.close()
        writer.close()
        for s, h in old_handlers.items():
            signal.signal(s, h)
    result = {"step": step, "workdir": str(workdir), "finished": step >= total}
    if step >= total and val_eps and config.train.eval_episodes:
        from sage_jax.training.offline_eval import evaluate_offline
        scores = evaluate_offline(model, schedule, state.inference_params, dataset, val_eps[: int(config.train.eval_episodes)],
                                  transform, config)
        result.update(scores)
        if is_chief:
            (workdir / "offline_eval.json").write_text(json.dumps(scores, indent=1) + "\n")
            logging.info("held-out: %s", scores)
    ckpt.close()
    return result
