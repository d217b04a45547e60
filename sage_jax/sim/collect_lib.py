"""Collect scripted demonstrations into a dataset directory (`sage_jax.data.dataset`).

    from sage_jax.sim.collect_lib import collect
    collect("push_buttons", episodes=150, out="runs/push_buttons/data", workers=2)

Episodes run in worker processes (each builds its own scene and renderer); only this
process writes the dataset, in episode order. Episode i's seed depends only on (seed, i),
so a rerun continues an interrupted collection to N episodes and gives the same data.
An episode whose expert fails is retried with the next attempt's seed.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from sage_jax.data.dataset import Dataset, Labels
from sage_jax.sim import scene
from sage_jax.sim.registry import endless_names, parse_task
from sage_jax.sim.rollout import check_rates

MAX_ATTEMPTS = 5
_WORKER: dict = {}


@dataclasses.dataclass(frozen=True)
class DemoSettings:
    """How the expert's demonstrations vary (`collect`'s arguments of the same names). A dataset records
    them in its metadata, and a continued collection must match them. The defaults are the values of the
    datasets made before each setting existed, which do not record it (`UNRECORDED_SETTINGS`)."""

    perturb: float = 0.0
    near_miss: float = 0.0
    detour: float = 0.0
    empty_detour: float = 0.0
    aim_detour: float = 0.0
    low_aim_detour: float = 0.0
    pregrasp_pause: float = 0.0
    placements: int = 0

    def __post_init__(self):
        # plain Python numbers, as the manifest's JSON records them and a continued collection compares them
        for f in dataclasses.fields(self):
            cast = int if f.type == "int" else float
            object.__setattr__(self, f.name, cast(getattr(self, f.name)))

    def episode_kwargs(self) -> dict:
        """The keyword arguments of `sage_jax.sim.rollout.expert_episode`: every setting but placements, a goal
        of the task (`_init_worker`)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "placements"}


# collect settings that datasets made before them do not record, with the value those datasets had
UNRECORDED_SETTINGS = dataclasses.asdict(DemoSettings())


def episode_seed(seed: int, index: int, attempt: int = 0) -> int:
    return int(np.random.SeedSequence([int(seed), int(index), int(attempt)]).generate_state(1)[0] & 0x7FFFFFFF)


def _init_worker(task: str, variant: str | None, image_size: int, boundary: str, demo: DemoSettings) -> None:
    from sage_jax.sim import make_env

    _WORKER["env"] = make_env(task, variant, image_size=image_size)
    if demo.placements:
        _WORKER["env"].task.set_goal(demo.placements)
    _WORKER["boundary"] = boundary
    _WORKER["demo"] = demo


def _run_episode(args: tuple[int, int]) -> dict:
    from sage_jax.sim import make_expert
    from sage_jax.sim.rollout import expert_episode

    seed, index = args
    env = _WORKER["env"]
    for attempt in range(MAX_ATTEMPTS):
        s = episode_seed(seed, index, attempt)
        ep = expert_episode(env, make_expert(env, seed=s, boundary=_WORKER["boundary"]), s,
                            **_WORKER["demo"].episode_kwargs())
        if ep["info"]["success"]:
            break
    ep["info"].update(index=int(index), attempt=attempt)
    return ep


def _format_eta(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    return f"{seconds // 3600}h{seconds // 60 % 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


def _open_or_create(out: Path, task: str, variant, image_size: int, boundary: str, seed: int, env_spec,
                    task_version: int, demo: DemoSettings) -> Dataset:
    # flag settings a dataset must share with this call; the task version is checked apart, since a dataset
    # that records none is version 1
    settings = {"variant": variant, "boundary": boundary, "seed": int(seed), "image_size": int(image_size),
                **dataclasses.asdict(demo)}
    wanted = {**settings, "task_version": int(task_version)}
    if (out / "manifest.json").exists():
        ds = Dataset.open(out)
        if ds.task != task:
            raise ValueError(f"{out}: holds a dataset of task {ds.task!r}, not {task!r} (flag --task); "
                             f"choose another --out")
        meta = ds.manifest.get("metadata", {})
        old_version = meta.get("task_version", 1)
        if old_version != wanted["task_version"]:
            raise ValueError(f"{out}: dataset was collected with version {old_version} of task {task!r}, and this "
                             f"code makes version {wanted['task_version']} (its scene or expert changed); choose "
                             f"another --out")
        for key, value in settings.items():
            if meta.get(key, UNRECORDED_SETTINGS.get(key, value)) != value:
                raise ValueError(f"{out}: dataset was collected with {key}={meta.get(key)!r}, not {value!r} "
                                 f"(flag --{key if key != 'variant' else 'task'}); choose another --out to change it")
        return ds
    return Dataset.create(out, task=task, fps=env_spec.fps, stage_names=env_spec.stage_names,
                          cameras={k: v[:2] for k, v in env_spec.cameras.items()},
                          proprio_dim=env_spec.proprio_dim, action_dim=env_spec.action_dim,
                          metadata={**wanted, "source": "sim", "collector": "sage_jax.sim.collect_lib",
                                    "camera_intrinsics": {"camera0": {"fovy_deg": scene.CAMERA_FOVY,
                                                                      "mount": "wrist"}}})


def collect(task: str, episodes: int, out, workers: int = 2, image_size: int = 96,
            boundary: str = "post_placement", seed: int = 0, perturb: float = 0.0, near_miss: float = 0.0,
            detour: float = 0.0, placements: int = 0, empty_detour: float = 0.0, aim_detour: float = 0.0,
            low_aim_detour: float = 0.0, pregrasp_pause: float = 0.0,
            log: Callable[[str], None] | None = None) -> dict:
    """Collect (or continue collecting) ``episodes`` expert episodes of ``task[:variant]`` into ``out``.

    perturb: scale in metres of the disturbances of the executed TCP targets (`sage_jax.sim.perturb`);
    the recorded actions stay the expert's. 0 = clean demonstrations.
    near_miss: probability per press, grasp or dip that the expert's attempt is made to miss, and then
    retried (`sage_jax.sim.perturb.NearMiss`); the recorded actions stay the expert's. 0 = none.
    detour: probability per approach that the expert first hovers over a block of another colour, the
    recorded actions heading for the right block (`sage_jax.sim.experts.sort_blocks`; sort_blocks only).
    empty_detour: probability per approach that the detour also stops over an empty rack slot (alone when
    the approach has no wrong-colour detour; sort_blocks only). 0 = none.
    aim_detour: probability per grasp that the descent first stops beside the block, then over it, the recorded
    actions going straight down to it (`sage_jax.sim.experts.sort_blocks`; sort_blocks only). 0 = none.
    low_aim_detour: probability per grasp (where no aim detour was drawn) that the descent first stops at grasp
    height beside the block and slides over it with the gripper open, the recorded actions going straight down
    (sort_blocks only). 0 = none.
    pregrasp_pause: probability per grasp that the descent stops over the block at a pre-grasp height and
    waits there before it goes down, executed and recorded alike (sort_blocks only). 0 = none.
    placements: endless variants (`sage_jax.sim.registry.ENDLESS_VARIANTS`): end each episode after this
    many placements, so that the demonstrations show the stage wrapping from the last stage to the first;
    0 = the protocol's goal (50).

    Returns a summary: episodes written now, frames, seconds, frames/s, total episodes.
    """
    from sage_jax.sim import make_env, make_expert

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    name, variant = parse_task(task)
    out = Path(out)
    probe = make_env(name, variant, image_size=image_size)
    expert = make_expert(probe, boundary=boundary)  # validates the boundary for this task before any work
    if perturb < 0:
        raise ValueError(f"perturb={perturb}: expected a disturbance scale >= 0 metres (0 = none)")
    if not 0 <= near_miss <= 1:
        raise ValueError(f"near_miss={near_miss}: expected a probability per attempt in [0, 1] (0 = none)")
    rates = {"detour": detour, "empty_detour": empty_detour, "aim_detour": aim_detour,
             "low_aim_detour": low_aim_detour, "pregrasp_pause": pregrasp_pause}
    check_rates(rates, expert, name)
    if placements:
        for_endless = f"flag --placements is for {' and '.join(endless_names())}"
        if not hasattr(probe.task, "set_goal"):
            raise ValueError(f"placements={placements}: task {name!r} has no endless variant ({for_endless})")
        try:
            probe.task.set_goal(placements)
        except ValueError as e:
            raise ValueError(f"{e} ({for_endless})") from None
    demo = DemoSettings(perturb=perturb, near_miss=near_miss, placements=placements, **rates)
    ds = _open_or_create(out, name, variant, image_size, boundary, seed, probe.spec, probe.task.version, demo)
    probe.close()
    start = len(ds)
    todo = [(seed, i) for i in range(start, int(episodes))]
    if not todo:
        log(f"collect {task}: {out} already holds {start} episodes (>= {episodes}); nothing to do")
        return {"written": 0, "frames": 0, "seconds": 0.0, "frames_per_s": 0.0, "episodes": start}
    log(f"collect {task}: episodes {start}..{episodes - 1} into {out} with {workers} worker(s)")
    t0 = time.time()
    frames = 0
    failures = 0

    def write(n: int, ep: dict) -> None:
        nonlocal frames, failures
        ds.append_episode(rgb=ep["rgb"], proprio=ep["proprio"], action=ep["action"],
                          action_weight=ep.get("action_weight"), labels=Labels.from_stages(ep["stage"], "sim"),
                          info=ep["info"])
        frames += len(ep["action"])
        failures += 0 if ep["info"]["success"] else 1
        dt = time.time() - t0
        rate = frames / max(dt, 1e-9)
        eta = dt / n * (len(todo) - n)
        log(f"collect {task}: {start + n}/{episodes} episodes, {frames} frames, {rate:.0f} frames/s, "
            f"ETA {_format_eta(eta)}" + (f", {failures} expert failure(s)" if failures else ""))

    worker_args = (name, variant, image_size, boundary, demo)
    if workers <= 1:
        _init_worker(*worker_args)
        for n, args in enumerate(todo, 1):
            write(n, _run_episode(args))
        _WORKER.clear()
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(int(workers), initializer=_init_worker, initargs=worker_args) as pool:
            for n, ep in enumerate(pool.imap(_run_episode, todo), 1):
                write(n, ep)
    seconds = time.time() - t0
    return {"written": len(todo), "frames": frames, "seconds": seconds, "frames_per_s": frames / max(seconds, 1e-9),
            "episodes": len(ds), "expert_failures": failures}
