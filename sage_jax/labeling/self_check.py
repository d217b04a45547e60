"""The auto-label model's self-check: its free-running recurrence over the episodes it was trained on,
against their manual labels.

Training sees windows of 24 frames; `apply` runs the recurrence over whole episodes from the initial
stage. A model can fit every window and still, over a whole episode, fall back at a boundary of two
look-alike stages and stay one stage behind from there on. On sort_blocks (157 episodes, b = 20) the
runs that collapsed to 47–72 % on the unlabeled episodes scored as badly on their own labeled
episodes, and the runs that labeled well scored 99–100 % there. Retrain such a model (another
``--config.seed``) instead of applying it. The check costs one `apply` over the labeled episodes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sage_jax.data.dataset import Dataset

PASS_ACCURACY = 0.9  # an episode below it counts as mislabeled (the paper's threshold)


def self_check(loaded, dataset: Dataset, episodes, *, threshold: float = PASS_ACCURACY) -> dict:
    """Per-episode frame accuracy of the free-running estimate (argmax) against the episodes' labels."""
    from sage_jax.labeling.apply import online_probs
    per = {}
    for i, probs, _ in online_probs(loaded, dataset, [dataset.index_of(e) for e in episodes]):
        labels = dataset.read_labels(i)
        per[dataset.episode_ids[i]] = float(np.mean(probs.argmax(-1) == labels.stage))
    acc = list(per.values())
    failed = sorted(e for e, a in per.items() if a < threshold)
    return {"episodes": len(per), "threshold": threshold, "mean_accuracy": float(np.mean(acc)) if acc else None,
            "min_accuracy": float(min(acc)) if acc else None, "below_threshold": failed,
            "passed": not failed, "per_episode": per}


def check_and_record(workdir, dataset_path, episodes, log=print) -> dict:
    """Run `self_check` on a trained workdir, write WORKDIR/self_check.json, and warn when it fails."""
    from sage_jax.labeling.model_io import load_model
    result = self_check(load_model(workdir), Dataset.open(dataset_path), episodes)
    path = Path(workdir) / "self_check.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(path)
    if not result["passed"]:
        log(f"WARNING: {workdir}: the auto-label model does not reproduce its own labeled episodes: "
            f"{len(result['below_threshold'])} of {result['episodes']} below {100 * result['threshold']:.0f} % "
            f"frame accuracy when run free over the whole episode (mean {100 * result['mean_accuracy']:.1f} %). "
            f"Its labels would be as bad; retrain it in a new --workdir with another --config.seed "
            f"(see {path})")
    return result


def recorded_summary(workdir, dataset_path, episodes, log=print) -> dict:
    """The self-check of a trained workdir without its per-episode list: WORKDIR/self_check.json if it
    was recorded, else `check_and_record` now."""
    path = Path(workdir) / "self_check.json"
    result = json.loads(path.read_text()) if path.exists() else check_and_record(workdir, dataset_path, episodes, log)
    return {k: v for k, v in result.items() if k != "per_episode"}
