"""Metrics: a log line with steps/s and ETA, JSON lines, and TensorBoard event files
(through tensorboardX; no TensorFlow)."""

from __future__ import annotations

import json
import time
from pathlib import Path

from absl import logging


class MetricWriter:
    def __init__(self, workdir, *, tensorboard: bool = True, enabled: bool = True):
        self.enabled = enabled
        self.path = Path(workdir) / "metrics.jsonl"
        self._tb = None
        if enabled and tensorboard:
            try:
                from tensorboardX import SummaryWriter
                self._tb = SummaryWriter(str(Path(workdir) / "tensorboard"))
            except ImportError:  # optional
                logging.warning("tensorboardX is not installed; writing JSON lines only")

    def write(self, step: int, scalars: dict) -> None:
        if not self.enabled:
            return
        row = {"step": int(step), **{k: float(v) for k, v in scalars.items()}}
        with open(self.path, "a") as f:
            f.write(json.dumps(row) + "\n")
        if self._tb is not None:
            for k, v in scalars.items():
                self._tb.add_scalar(k, float(v), int(step))
            self._tb.flush()

    def close(self):
        if self._tb is not None:
            self._tb.close()


class Progress:
    """Steps/s and ETA that skip the first (compiling) steps."""

    def __init__(self, start_step: int, total_steps: int, skip: int = 2):
        self.total = total_steps
        self.skip_until = start_step + skip
        self._t0 = None
        self._s0 = None

    def update(self, step: int) -> tuple[float, float]:
        now = time.perf_counter()
        if step >= self.skip_until and self._t0 is None:
            self._t0, self._s0 = now, step
        if self._t0 is None or step <= self._s0:
            return float("nan"), float("nan")
        rate = (step - self._s0) / (now - self._t0)
        return rate, (self.total - step) / rate

    @staticmethod
    def format_eta(seconds: float) -> str:
        if seconds != seconds:
            return "?"
        seconds = int(seconds)
        h, rem = divmod(seconds, 3600)
        m, s = divmod(rem, 60)
        return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"
