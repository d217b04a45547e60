"""A trial's stage timeline as a PNG: predicted stage probabilities against the ground truth (cv2, no matplotlib)."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

# BGR colours, one per stage (cycled)
PALETTE = [(60, 180, 255), (180, 105, 255), (230, 120, 40), (80, 200, 80), (60, 60, 220), (200, 200, 60)]
ROW_H = 46
LEFT = 110
TOP = 34


def draw_timeline(stage_probs: np.ndarray, gt_stage: np.ndarray, stage_names: Sequence[str], title: str = "",
                  px_per_step: int = 3) -> np.ndarray:
    """RGB uint8 image: one row per stage (probability curve, ground truth shaded), a GT strip on top."""
    probs = np.asarray(stage_probs, np.float32).reshape(len(gt_stage), -1)
    gt = np.asarray(gt_stage, np.int64)
    T, K = probs.shape
    K = max(K, len(stage_names))
    px = max(1, min(px_per_step, 1600 // max(T, 1)))
    W = LEFT + T * px + 20
    H = TOP + 16 + K * ROW_H + 30
    img = np.full((H, W, 3), 255, np.uint8)
    cv2.putText(img, title[:120], (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    # ground-truth strip
    for t in range(T):
        x = LEFT + t * px
        cv2.rectangle(img, (x, TOP), (x + px - 1, TOP + 10), PALETTE[gt[t] % len(PALETTE)], -1)
    cv2.putText(img, "truth", (8, TOP + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for k in range(K):
        y0 = TOP + 16 + k * ROW_H
        y1 = y0 + ROW_H - 6
        colour = PALETTE[k % len(PALETTE)]
        light = tuple(int(255 - (255 - c) * 0.25) for c in colour)
        for t in np.flatnonzero(gt == k):
            x = LEFT + t * px
            cv2.rectangle(img, (x, y0), (x + px - 1, y1), light, -1)
        cv2.rectangle(img, (LEFT, y0), (LEFT + T * px, y1), (180, 180, 180), 1)
        name = stage_names[k] if k < len(stage_names) else f"stage {k}"
        cv2.putText(img, name[:14], (8, (y0 + y1) // 2 + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        if k < probs.shape[1] and T > 0:
            ys = y1 - np.clip(probs[:, k], 0, 1) * (y1 - y0)
            pts = np.stack([LEFT + np.arange(T) * px + px // 2, ys], 1).astype(np.int32)
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
    y = H - 10
    cv2.putText(img, f"steps 0..{T}  (line: predicted probability; shading and strip: ground truth)",
                (LEFT, y), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (60, 60, 60), 1, cv2.LINE_AA)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def save_png(path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
