"""How far a checkpoint's action chunks move with each inference weight precision, against float32.

Replays recorded episodes through ``Policy.step`` (the stage recurrence on every frame, a chunk every
n_action_steps) once per precision, with the same seed, so each chunk differs from its float32 twin by
the weights' rounding alone; prints and writes the distance of the chunks' positions (mm).
``int8_all`` puts every conv kernel in int8, whatever its size (`precision.INT8_MIN_SIZE` = 0): the
harshest case, and the only one that reaches a small UNet like configs/sim_cpu.py's, whose kernels are all
below the default bound.

    python launch/weights_deviation.py --checkpoint runs/pb_sage --dataset data/push_buttons \
        --episodes 0,1,2 --out weights_deviation.json
"""

from __future__ import annotations

import json

import numpy as np
from absl import app, flags

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Checkpoint directory.", required=True)
flags.DEFINE_string("dataset", None, "Dataset directory (the episodes to replay).", required=True)
flags.DEFINE_list("episodes", ["0", "1", "2"], "Episode indices.")
flags.DEFINE_integer("seed", 3, "Sampling seed (the same for every precision).")
flags.DEFINE_string("out", "weights_deviation.json", "Output JSON.")

VARIANTS = (("bfloat16", "bfloat16", None), ("int8", "int8", None), ("int8_all", "int8", 0))


def replay_chunks(policy, ds, episodes) -> np.ndarray:
    """The position part of every chunk sampled while replaying ``episodes``: [N, horizon, 3]."""
    n = int(policy.spec.n_action_steps)
    out = []
    for e in episodes:
        ep = ds.load_episode(e)
        policy.reset()
        for t in range(ep.length):
            obs = {"rgb": {c: np.asarray(ep.rgb[c][t]) for c in ep.rgb}, "proprio": np.asarray(ep.proprio[t])}
            step = policy.step(obs, sample_chunk=t % n == 0)
            if step.action_chunk is not None:
                out.append(np.asarray(step.action_chunk)[:, :3])
    return np.stack(out)


def main(argv):
    del argv
    import jax

    from sage_jax.data.dataset import Dataset
    from sage_jax.models import precision
    from sage_jax.policy import Policy

    ds = Dataset.open(FLAGS.dataset)
    episodes = [int(e) for e in FLAGS.episodes]
    reference = replay_chunks(Policy.load(FLAGS.checkpoint, seed=FLAGS.seed), ds, episodes)
    default_bound = precision.INT8_MIN_SIZE
    results = {"checkpoint": FLAGS.checkpoint, "dataset": FLAGS.dataset, "episodes": episodes,
               "chunks": int(reference.shape[0]), "int8_min_size": default_bound, "deviation_mm": {}}
    for name, weights_dtype, min_size in VARIANTS:
        precision.INT8_MIN_SIZE = default_bound if min_size is None else min_size
        try:
            policy = Policy.load(FLAGS.checkpoint, seed=FLAGS.seed, weights_dtype=weights_dtype)
        finally:
            precision.INT8_MIN_SIZE = default_bound
        dist = np.linalg.norm(replay_chunks(policy, ds, episodes) - reference, axis=-1) * 1000.0
        n_int8 = sum(1 for v in jax.tree.leaves(policy.params["noise_predictor"]) if v.dtype == np.int8)
        results["deviation_mm"][name] = {"int8_kernels": n_int8, "median": round(float(np.median(dist)), 3),
                                         "p90": round(float(np.percentile(dist, 90)), 3),
                                         "max": round(float(dist.max()), 3)}
        print(f"{name}: {n_int8} int8 kernels; chunk positions differ from float32's by "
              f"{results['deviation_mm'][name]['median']:.2f} mm (median), {results['deviation_mm'][name]['max']:.2f} max")
    with open(FLAGS.out, "w") as f:
        json.dump(results, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    app.run(main)
