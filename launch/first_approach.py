"""Where a checkpoint heads first: from each demonstration's first frame (the home pose), sample a few action
chunks and compare the heading of each chunk's last target (in the table plane, from the TCP) with the
heading of the demonstrated action at the same index. A diagnosis for sort_blocks, whose first approach
decides the colour of the first grasp: a policy that reads the layout heads where the expert did (or to
another block of that colour), one that does not heads the same way whatever the scene. Reports the
episodes the run held out apart from those it trained on. The sort_blocks expert takes the second-nearest
block of the colour 3 times in 10, so a policy that reads the layout perfectly can still be far off the
demonstrated heading now and then; the push_buttons and wipe_dish experts have one first target.

    python launch/first_approach.py --checkpoint runs/sb_sage --dataset data/sort_blocks --samples 6 \
        --out first_approach.json
"""

from __future__ import annotations

import json

import numpy as np
from absl import app, flags

FLAGS = flags.FLAGS


def define_flags() -> None:
    """The script's flags, defined only when it runs (absl flags are global: a test that imports the
    module next to another launch script would otherwise define --dataset and --out twice)."""
    flags.DEFINE_string("checkpoint", None, "Training workdir or its checkpoints/ (the checkpoint names the "
                        "episodes it held out).", required=True)
    flags.DEFINE_integer("step", None, "Checkpoint step (default: the latest).")
    flags.DEFINE_string("dataset", None, "Dataset directory (the demonstrations).", required=True)
    flags.DEFINE_integer("every", 10, "Use every N-th episode.")
    flags.DEFINE_integer("samples", 6, "Chunks sampled per episode (different noise).")
    flags.DEFINE_string("out", "first_approach.json", "Output JSON.")


def heading_deg(v) -> float:
    return float(np.degrees(np.arctan2(v[1], v[0])))


def wrapped(a: float) -> float:
    """An angle difference in (-180, 180]."""
    return float(-((-a + 180.0) % 360.0 - 180.0))


def episode_row(policy, episode, samples: int) -> dict:
    """Heading errors (degrees, one per sampled chunk) of ``policy``'s first chunk from ``episode``'s first frame."""
    cam = next(iter(policy.spec.cameras))
    obs = {"rgb": {cam: np.asarray(episode.rgb[cam][0])}, "proprio": np.asarray(episode.proprio[0])}
    tcp = np.asarray(episode.proprio[0][:2], np.float64)
    errors, moved, demo = [], [], None
    for k in range(samples):
        policy.reset(seed=k)
        chunk = np.asarray(policy.step(obs, sample_chunk=True).action_chunk)
        i = min(len(chunk), len(episode.action)) - 1
        demo = np.asarray(episode.action[i][:2], np.float64)
        errors.append(wrapped(heading_deg(chunk[i, :2] - tcp) - heading_deg(demo - tcp)))
        moved.append(1e3 * float(np.linalg.norm(chunk[i, :2] - tcp)))
    return {"demo_heading_deg": round(heading_deg(demo - tcp), 1),
            "demo_moved_mm": round(1e3 * float(np.linalg.norm(demo - tcp)), 1),
            "heading_error_deg": [round(x, 1) for x in errors], "moved_mm": round(float(np.mean(moved)), 1)}


def summary(rows) -> dict:
    err = np.abs([x for r in rows for x in r["heading_error_deg"]])
    if not len(err):
        return {"episodes": 0}
    return {"episodes": len(rows), "median_abs_heading_error_deg": round(float(np.median(err)), 1),
            "share_within_20_deg": round(float(np.mean(err <= 20)), 3),
            "median_spread_across_samples_deg": round(float(np.median([np.std(r["heading_error_deg"])
                                                                        for r in rows])), 1)}


def main(argv):
    del argv
    from sage_jax.data.dataset import Dataset
    from sage_jax.policy import Policy
    from sage_jax.training.checkpoint import Checkpointer, find_checkpoint_dir

    policy = Policy.load(FLAGS.checkpoint, step=FLAGS.step)
    ds = Dataset.open(FLAGS.dataset)
    # the held-out episodes the run stored with its checkpoint (recomputing the split from the config
    # would differ once episodes are added to the dataset)
    ckpt = Checkpointer(find_checkpoint_dir(FLAGS.checkpoint), read_only=True)
    held_out = set(ckpt.restore_assets(policy.checkpoint_step)["dataset"]["val_episodes"])
    ckpt.close()
    rows = []
    for e in range(0, len(ds), max(1, FLAGS.every)):
        rows.append({"episode": e, "held_out": e in held_out, **episode_row(policy, ds.load_episode(e), FLAGS.samples)})
        print(json.dumps(rows[-1]))
    result = {"checkpoint": FLAGS.checkpoint, "step": FLAGS.step, "dataset": FLAGS.dataset, "samples": FLAGS.samples,
              "trained_on": summary([r for r in rows if not r["held_out"]]),
              "held_out": summary([r for r in rows if r["held_out"]]), "episodes": rows}
    print(json.dumps({k: result[k] for k in ("trained_on", "held_out")}))
    with open(FLAGS.out, "w") as f:
        json.dump(result, f, indent=1)


if __name__ == "__main__":
    define_flags()
    app.run(main)
