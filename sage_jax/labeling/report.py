"""`label report`: how good are the labels on disk, for episodes with ground truth?

Per-episode frame accuracy, the number of mislabeled episodes (accuracy < 90%, as in
the paper), the mean accuracy, and a PNG timeline per episode (ground truth, labels,
confidence) drawn with PIL. Where `apply` kept the online probabilities, the report also
scores offline smoothing (forward–backward, Viterbi) against the online recurrence.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from sage_jax.data.dataset import Dataset
from sage_jax.labeling.workspace import read_ground_truth

MISLABELED_BELOW = 0.9
PALETTE = [(230, 80, 70), (70, 120, 230), (240, 180, 40), (90, 190, 100), (170, 90, 200), (60, 190, 200),
           (240, 130, 180), (140, 140, 140)]
UNLABELED = (40, 40, 40)


def stage_colour(s: int):
    return UNLABELED if s < 0 else PALETTE[s % len(PALETTE)]


def timeline_image(rows: list[tuple[str, np.ndarray]], stage_names, confidence=None, title: str = "",
                   width: int = 900) -> Image.Image:
    """Stage timelines (one row per labeling) with an optional confidence curve, as an RGB image."""
    t_len = len(rows[0][1])
    left, row_h, gap, top = 90, 22, 6, 22
    conf_h = 40 if confidence is not None else 0
    legend_h = 20
    height = top + len(rows) * (row_h + gap) + conf_h + legend_h + 8
    img = Image.new("RGB", (left + width + 10, height), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    draw.text((4, 4), title, fill=(0, 0, 0))
    x_of = lambda t: left + int(round(t * width / max(1, t_len)))  # noqa: E731
    y = top
    for name, stage in rows:
        draw.text((4, y + 5), name, fill=(0, 0, 0))
        stage = np.asarray(stage)
        starts = np.concatenate([[0], np.flatnonzero(stage[1:] != stage[:-1]) + 1, [t_len]])
        for a, b in zip(starts[:-1], starts[1:]):
            draw.rectangle([x_of(a), y, max(x_of(a), x_of(b) - 1), y + row_h], fill=stage_colour(int(stage[a])))
        y += row_h + gap
    if confidence is not None:
        draw.text((4, y + 12), "confidence", fill=(0, 0, 0))
        c = np.clip(np.asarray(confidence, np.float64), 0, 1)
        pts = [(x_of(t + 0.5), y + conf_h - 2 - int(c[t] * (conf_h - 4))) for t in range(t_len)]
        draw.line([(left, y + conf_h - 2), (left + width, y + conf_h - 2)], fill=(200, 200, 200))
        if len(pts) > 1:
            draw.line(pts, fill=(0, 0, 0), width=1)
        y += conf_h
    x = left
    for k, name in enumerate(stage_names):
        draw.rectangle([x, y + 6, x + 10, y + 16], fill=stage_colour(k))
        draw.text((x + 14, y + 5), str(name), fill=(0, 0, 0))
        x += 14 + 8 * len(str(name)) + 16
    return img


def frame_accuracy(pred, truth) -> float:
    pred, truth = np.asarray(pred), np.asarray(truth)
    return float(np.mean(pred == truth)) if truth.size else float("nan")


def report(dataset: Dataset, out_dir=None, ground_truth=None, *, timelines: bool = True,
           threshold: float = MISLABELED_BELOW) -> dict:
    """Score the labels on disk against ground truth; write report.json (and timelines) to ``out_dir``."""
    out_dir = Path(out_dir) if out_dir else Path(dataset.root) / "labeling" / "report"
    out_dir.mkdir(parents=True, exist_ok=True)
    if timelines:
        (out_dir / "timelines").mkdir(exist_ok=True)
    per_episode = []
    for i, eid in enumerate(dataset.episode_ids):
        gt = read_ground_truth(dataset, i, ground_truth)
        if gt is None:
            continue
        lab = dataset.read_labels(i)
        pred = lab.stage if lab is not None else np.full(dataset.lengths[i], -1, np.int32)
        acc = frame_accuracy(pred, gt.stage)
        per_episode.append({"episode": eid, "index": i, "source": lab.source if lab is not None else None,
                            "frames": int(len(pred)), "accuracy": acc, "mislabeled": bool(acc < threshold)})
        if timelines:
            conf = lab.confidence if lab is not None else None
            img = timeline_image([("truth", gt.stage), (lab.source if lab else "none", pred)], dataset.stage_names,
                                 conf, title=f"{eid}  accuracy {acc:.1%}")
            img.save(out_dir / "timelines" / f"{eid}.png")
    if not per_episode:
        raise ValueError(f"{dataset.root}: no episode has ground-truth labels (looked in "
                         f"{ground_truth or Path(dataset.root) / 'ground_truth'}); make a workspace with "
                         f"python -m sage_jax.label fork, or pass --ground_truth")
    accs = np.array([e["accuracy"] for e in per_episode])
    auto = [e for e in per_episode if e["source"] != "manual"]
    frames = np.array([e["frames"] for e in per_episode])
    summary = {
        "dataset": str(dataset.root),
        "episodes_with_ground_truth": len(per_episode),
        "manual_episodes": sum(e["source"] == "manual" for e in per_episode),
        "mislabeled_threshold": threshold,
        "mislabeled_episodes": int(sum(e["mislabeled"] for e in per_episode)),
        "mean_accuracy": float(accs.mean()),
        "frame_weighted_accuracy": float((accs * frames).sum() / frames.sum()),
        "auto_mean_accuracy": float(np.mean([e["accuracy"] for e in auto])) if auto else None,
        "per_episode": per_episode,
    }
    # Where `apply` kept the online probabilities: what offline smoothing would have scored instead.
    comparison = smoothing_comparison(dataset, [e["index"] for e in auto], ground_truth=ground_truth,
                                      threshold=threshold)
    if comparison["online"]["episodes"]:
        summary["smoothing_vs_online"] = comparison
    (out_dir / "report.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


DEFAULT_COMPARISON = (("none", "left_to_right"), ("forward_backward", "left_to_right"),
                      ("viterbi", "left_to_right"), ("viterbi", "cycle"), ("io_forward_backward", "left_to_right"),
                      ("io_viterbi", "left_to_right"), ("io_viterbi", "cycle"))


def smoothing_comparison(dataset: Dataset, episodes, methods=DEFAULT_COMPARISON,
                         switch_prob: float = 0.05, ground_truth=None, initial_stage: int = 0,
                         threshold: float = MISLABELED_BELOW) -> dict:
    """Accuracy of the online recurrence vs offline smoothing, from the probabilities `apply` kept
    (``labeling/probs``), on ``episodes`` with ground truth. Nothing is written."""
    from sage_jax.labeling.apply import load_probs
    from sage_jax.labeling.smoothing import smooth
    out = {}
    for method, prior in methods:
        accs = []
        for i in episodes:
            probs, gt = load_probs(dataset, i), read_ground_truth(dataset, i, ground_truth)
            trans = load_probs(dataset, i, "transitions") if method.startswith("io_") else None
            if probs is None or gt is None or (method.startswith("io_") and trans is None):
                continue
            stage, _ = smooth(probs, method, prior, switch_prob, initial_stage, trans)
            accs.append(frame_accuracy(stage, gt.stage))
        key = method if method == "none" else f"{method}/{prior}"
        out["online" if method == "none" else key] = {
            "episodes": len(accs), "mean_accuracy": float(np.mean(accs)) if accs else None,
            "mislabeled_episodes": int(sum(a < threshold for a in accs))}
    return out
