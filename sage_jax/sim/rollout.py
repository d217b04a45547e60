"""Run one scripted-expert episode and return it in the dataset layout (DESIGN §3)."""

from __future__ import annotations

import numpy as np

from sage_jax.sim.perturb import ActionPerturbation, NearMiss


# the expert's rates whose segments an episode's info counts, by their tag (`expert.events`): every rate of
# `expert_episode` but empty_detour, whose stops are part of "detour" segments
_COUNTED_RATES = ("detour", "aim_detour", "low_aim_detour", "pregrasp_pause")


def check_detour(detour: float, expert, task: str, name: str = "detour") -> None:
    """ValueError unless ``detour`` (flag ``--name``) is a probability and ``expert`` makes detours (or it is
    0)."""
    if not 0 <= detour <= 1:
        raise ValueError(f"{name}={detour}: expected a probability per approach in [0, 1] (0 = none)")
    if detour and not expert.supports_detour:
        raise ValueError(f"{name}={detour}: the {task} expert has no such option (only sort_blocks has; "
                         f"flag --{name} is for sort_blocks)")


def check_rates(rates: dict[str, float], expert, task: str) -> None:
    """`check_detour` of each of ``rates`` (the expert's rate names, as flags, to their values)."""
    for name, rate in rates.items():
        check_detour(rate, expert, task, name)


def expert_episode(env, expert, seed: int, max_steps: int | None = None, scene_seed: int | None = None,
                   perturb: float = 0.0, near_miss: float = 0.0, detour: float = 0.0,
                   empty_detour: float = 0.0, aim_detour: float = 0.0, low_aim_detour: float = 0.0,
                   pregrasp_pause: float = 0.0) -> dict:
    """Frames, proprio, actions and per-frame stage labels of one expert episode.

    Frame t holds the observation at time t, the action the expert took from it, and the
    stage the robot was working on at that observation (under the expert's boundary).
    The scene is drawn from ``scene_seed`` if given (one fixed scene, experts varying), else ``seed``.
    perturb: scale in metres of the TCP disturbances added to the executed actions (`perturb.py`);
    the recorded actions stay the expert's. 0 = none.
    near_miss: probability that a press, grasp or dip of the expert is made to miss and then retried
    (`perturb.NearMiss`); the recorded actions stay the expert's, and ``action_weight`` is 0 at the
    steps of each missed attempt and its rise (`NearMiss.off_target`), 1 elsewhere. 0 = none.
    detour: probability per approach that the expert first hovers over a block of another colour, the
    recorded actions heading for the right one (`experts.sort_blocks`; sort_blocks only). 0 = none.
    empty_detour: probability per approach that the detour also stops over an empty rack slot (alone when
    the approach has no wrong-colour detour; `experts.sort_blocks`; sort_blocks only). 0 = none.
    aim_detour: probability per grasp that the descent first stops beside the block and then comes over it, the
    recorded actions going straight down to it (`experts.sort_blocks`; sort_blocks only). 0 = none.
    low_aim_detour: probability per grasp (where no aim detour was drawn) that the descent first stops at grasp
    height beside the block and slides over it, gripper open, the recorded actions going straight down to it
    (`experts.sort_blocks`; sort_blocks only). 0 = none.
    pregrasp_pause: probability per grasp that the descent stops over the block at a pre-grasp height and waits
    there, executed and recorded alike (`experts.sort_blocks`; sort_blocks only). 0 = none.
    """
    rates = {"detour": float(detour), "empty_detour": float(empty_detour), "aim_detour": float(aim_detour),
             "low_aim_detour": float(low_aim_detour), "pregrasp_pause": float(pregrasp_pause)}
    check_rates(rates, expert, env.spec.task)
    for name, rate in rates.items():
        setattr(expert, name, rate)
    obs = env.reset(seed=seed if scene_seed is None else scene_seed)
    max_steps = max_steps or env.task.max_steps
    disturb = ActionPerturbation(perturb, seed)
    miss = NearMiss(near_miss, seed)
    rgb, proprio, action, stage, weight = [], [], [], [], []
    disturbed = 0
    res = None
    for _ in range(max_steps):
        a = expert.act(obs)
        rgb.append(obs["rgb"]["camera0"])
        proprio.append(obs["proprio"])
        action.append(a)
        stage.append(env.status()[0])
        executed = disturb.apply(a)
        executed[:3] += (miss.offset(expert) + expert.executed_offset).astype(np.float32)
        weight.append(0.0 if miss.off_target else 1.0)
        disturbed += bool(np.any(executed[:3] != a[:3]))
        res = env.step(executed)
        obs = res.obs
        if res.done:
            break
    _, completed, failed, _ = env.status()
    success = bool(env.task.succeeded)
    return {
        "rgb": {"camera0": np.stack(rgb)},
        "proprio": np.stack(proprio).astype(np.float32),
        "action": np.stack(action).astype(np.float32),
        "action_weight": np.asarray(weight, np.float32),
        "stage": expert.stage_labels(np.asarray(stage, np.int32)),
        "info": {"seed": int(seed), "success": success, "stages_completed": int(completed),
                 "failed": bool(failed), "steps": len(action), "task": env.spec.task,
                 "variant": env.task.variant, "boundary": expert.boundary,
                 "failure_reason": env.task.failure_reason, "perturb": float(perturb),
                 "disturbed_frames": int(disturbed), "near_miss": float(near_miss),
                 "near_misses": int(miss.misses), **rates,
                 **{f"{r}s": sum(tag == r for tag, _ in expert.events) for r in _COUNTED_RATES}},
    }
