"""Whether two checkpoints hold the same inference weights, to the bit, and if not how far apart they are.

A training on this machine's CPU with the same dataset, config and seed has repeated its weights to the
bit (RESULTS.md, 2026-12-25 ninth run), so a retrained run can stand for a lost or mis-timed one only if
this says so. Compares the ``params`` item of each checkpoint (the EMA weights a policy acts with).

    python launch/same_weights.py --a runs/sort_blocks_sage --b runs/sort_blocks_sage_again \
        [--step_a 9000] [--step_b 9000] --out same_weights.json
"""

from __future__ import annotations

import json

import numpy as np
from absl import app, flags

FLAGS = flags.FLAGS


def define_flags():
    """The command line's flags, defined only when run as a script, so that importing ``compare`` (as the
    tests do) adds no absl flags beside another module's."""
    flags.DEFINE_string("a", None, "First training workdir (or its checkpoints/).", required=True)
    flags.DEFINE_string("b", None, "Second training workdir (or its checkpoints/).", required=True)
    flags.DEFINE_integer("step_a", None, "Step of --a (default: its latest checkpoint).")
    flags.DEFINE_integer("step_b", None, "Step of --b (default: its latest checkpoint).")
    flags.DEFINE_string("out", None, "Output JSON (optional).")


def saved_params(path, step=None):
    """(step, {leaf path: array}) of a checkpoint's ``params`` item, as written."""
    import jax

    from sage_jax.training.checkpoint import Checkpointer, find_checkpoint_dir
    ckpt = Checkpointer(find_checkpoint_dir(path), read_only=True)
    try:
        step = ckpt.latest_step() if step is None else step
        params = ckpt.restore_as_saved(step, "params")
    finally:
        ckpt.close()
    leaves = jax.tree_util.tree_leaves_with_path(params)
    return int(step), {jax.tree_util.keystr(k): np.asarray(v) for k, v in leaves}


def compare(a: dict, b: dict) -> dict:
    """Counts of arrays equal to the bit, the largest absolute difference, and the arrays only one side has
    or whose shapes differ (then the two are not the same model and nothing else is compared)."""
    only_a, only_b = sorted(set(a) - set(b)), sorted(set(b) - set(a))
    shape = sorted(k for k in set(a) & set(b) if a[k].shape != b[k].shape or a[k].dtype != b[k].dtype)
    result = {"arrays": len(set(a) | set(b)), "only_in_a": only_a, "only_in_b": only_b, "shape_or_dtype_differs": shape}
    if only_a or only_b or shape:
        result.update(same_model=False, identical=False)
        return result
    equal, worst, worst_key = 0, 0.0, None
    for k in sorted(a):
        x, y = a[k], b[k]
        if x.tobytes() == y.tobytes():
            equal += 1
            continue
        d = float(np.max(np.abs(x.astype(np.float64) - y.astype(np.float64))))
        if d >= worst:
            worst, worst_key = d, k
    result.update(same_model=True, identical=equal == len(a), bitwise_equal_arrays=equal,
                  max_abs_difference=worst, largest_difference_in=worst_key)
    return result


def main(argv):
    del argv
    from sage_jax.training.checkpoint import CheckpointError
    loaded = []
    for flag, path, step in (("--a", FLAGS.a, FLAGS.step_a), ("--b", FLAGS.b, FLAGS.step_b)):
        try:
            loaded.append(saved_params(path, step))
        except (CheckpointError, FileNotFoundError, ValueError) as e:
            raise SystemExit(f"{flag}={path}: cannot read its checkpoint's params ({e})") from None
    (step_a, a), (step_b, b) = loaded
    result = {"a": FLAGS.a, "step_a": step_a, "b": FLAGS.b, "step_b": step_b, **compare(a, b)}
    if not result["same_model"]:
        print(f"not the same model: {len(result['only_in_a'])} arrays only in --a, {len(result['only_in_b'])} only "
              f"in --b, {len(result['shape_or_dtype_differs'])} with another shape or dtype")
    elif result["identical"]:
        print(f"identical: all {result['arrays']} arrays of {FLAGS.a} (step {step_a}) and {FLAGS.b} (step {step_b}) "
              f"are equal to the bit")
    else:
        print(f"different: {result['bitwise_equal_arrays']} of {result['arrays']} arrays equal to the bit; largest "
              f"difference {result['max_abs_difference']:.3g} in {result['largest_difference_in']}")
    if FLAGS.out:
        with open(FLAGS.out, "w") as f:
            json.dump(result, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    define_flags()
    app.run(main)
