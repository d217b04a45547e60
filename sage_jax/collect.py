"""Collect scripted demonstrations of a simulated task into a dataset directory.

    python -m sage_jax.collect --task push_buttons --episodes 150 --out runs/push_buttons/data

Resumable: rerunning with the same flags continues to --episodes. Labels are the
simulator's ground-truth stages (source "sim").
"""

from __future__ import annotations

import json
import sys

from absl import app, flags

from sage_jax.sim.registry import endless_names, list_tasks

_TASK = flags.DEFINE_string("task", "push_buttons", f"task[:variant], one of: {', '.join(list_tasks())}")
_EPISODES = flags.DEFINE_integer("episodes", 150, "total episodes the dataset should hold")
_OUT = flags.DEFINE_string("out", None, "dataset directory (created, or continued if it exists)")
_WORKERS = flags.DEFINE_integer("workers", 2, "parallel worker processes (1 = in this process)")
_IMAGE_SIZE = flags.DEFINE_integer("image_size", 96, "wrist camera resolution (square, pixels)")
_BOUNDARY = flags.DEFINE_enum("boundary", "post_placement", ["post_placement", "pre_grasp"],
                              "stage-boundary definition of the labels (pre_grasp: sort_blocks only)")
_SEED = flags.DEFINE_integer("seed", 0, "base seed; episode i's seed depends only on (seed, i)")
_PERTURB = flags.DEFINE_float("perturb", 0.0, "scale in metres of the TCP disturbances added to the executed "
                              "actions, recorded actions staying the expert's (DART-style; sage_jax.sim.perturb); "
                              "0 = clean demonstrations")
_NEAR_MISS = flags.DEFINE_float("near_miss", 0.0, "probability per press, grasp or dip that the expert's attempt is "
                                "made to miss (beside the target, or above the water) and is then retried, recorded "
                                "actions staying the expert's (sage_jax.sim.perturb.NearMiss); 0 = none")
_DETOUR = flags.DEFINE_float("detour", 0.0, "sort_blocks: probability per approach that the arm first hovers over a "
                             "block of another colour, recorded actions heading for the right block "
                             "(sage_jax.sim.experts.sort_blocks); 0 = none")
_EMPTY_DETOUR = flags.DEFINE_float("empty_detour", 0.0, "sort_blocks: probability per approach that the arm "
                                   "(also) hovers over an empty rack slot, recorded actions heading for the right "
                                   "block (sage_jax.sim.experts.sort_blocks); 0 = none")
_AIM_DETOUR = flags.DEFINE_float("aim_detour", 0.0, "sort_blocks: probability per grasp that the descent first "
                                 "stops 25-40 mm beside the block, above its top, then over it, recorded actions "
                                 "going straight down to it (sage_jax.sim.experts.sort_blocks); 0 = none")
_LOW_AIM_DETOUR = flags.DEFINE_float("low_aim_detour", 0.0, "sort_blocks: probability per grasp (where no aim "
                                     "detour was drawn) that the descent first stops at grasp height 25-40 mm "
                                     "beside the block, between the open jaws' line, and slides over it, recorded "
                                     "actions going straight down (sage_jax.sim.experts.sort_blocks); 0 = none")
_PREGRASP_PAUSE = flags.DEFINE_float("pregrasp_pause", 0.0, "sort_blocks: probability per grasp that the "
                                     "descent stops over the block 55-70 mm above the table for 4-8 steps "
                                     "before it goes down, executed and recorded alike "
                                     "(sage_jax.sim.experts.sort_blocks); 0 = none")
_PLACEMENTS = flags.DEFINE_integer("placements", 0, f"the endless variants ({', '.join(endless_names())}): "
                                  "end each episode after "
                                  "this many placements (e.g. 6: past the 4th the demonstrations show the stage "
                                  "wrapping from blue_2 to red_1, as the endless protocol does); 0 = the endless "
                                  "protocol's 50")


def main(argv) -> None:
    del argv
    from sage_jax.sim.collect_lib import collect

    if not _OUT.value:
        raise app.UsageError("flag --out: give the dataset directory")
    try:
        summary = collect(_TASK.value, _EPISODES.value, _OUT.value, workers=_WORKERS.value,
                          image_size=_IMAGE_SIZE.value, boundary=_BOUNDARY.value, seed=_SEED.value,
                          perturb=_PERTURB.value, near_miss=_NEAR_MISS.value, detour=_DETOUR.value,
                          placements=_PLACEMENTS.value, empty_detour=_EMPTY_DETOUR.value,
                          aim_detour=_AIM_DETOUR.value, low_aim_detour=_LOW_AIM_DETOUR.value,
                          pregrasp_pause=_PREGRASP_PAUSE.value)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    print(json.dumps(summary))


if __name__ == "__main__":
    app.run(main)
