"""``run_robot --record DIR``: episodes in the dataset format (sage_jax.data.dataset) with the predicted stages.

Crash safety: while an episode runs, every tick is written at once to its own small file
``DIR/.pending/<episode>/tick_000123.npz`` (temporary name, then rename), so a crash loses at most
the tick being written.  When the episode ends it is *finalised*: the ticks are stacked and
appended to the dataset (``Dataset.append_episode``, itself atomic), with labels =
argmax of the predicted stage probabilities (source ``auto``, confidence = their max), and the
pending folder is removed.  A pending folder left by a crash is finalised the next time a
recorder opens ``DIR`` (``info.json`` then says ``"recovered": true``).  No pickle anywhere.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np

from sage_jax.data.dataset import Dataset, Labels

PENDING = ".pending"


class EpisodeRecorder:
    def __init__(self, root, *, task: str, fps: float, stage_names, cameras: Mapping[str, Any],
                 camera_name: str = "camera0", metadata: Optional[Mapping] = None, log=print):
        self.root = Path(root)
        self.camera_name = camera_name
        self.log = log
        self.dataset = Dataset.create(self.root, task=task, fps=fps, stage_names=list(stage_names),
                                      cameras={k: tuple(v)[:2] for k, v in cameras.items()},
                                      metadata=dict(metadata or {}), exist_ok=True)
        if self.dataset.task != task or list(self.dataset.stage_names) != list(stage_names):
            raise ValueError(f"--record {self.root}: the dataset there is for task {self.dataset.task!r} with stages "
                             f"{self.dataset.stage_names}, expected task {task!r} with stages {list(stage_names)}; "
                             "use another directory")
        self._dir: Optional[Path] = None
        self._n = 0
        self._info: dict = {}
        self.recovered = self.recover()

    # ------------------------------------------------------------------ recovery
    def recover(self) -> list[str]:
        pending = self.root / PENDING
        ids = []
        if not pending.exists():
            return ids
        for d in sorted(p for p in pending.iterdir() if p.is_dir()):
            info = {}
            meta = d / "episode.json"
            if meta.exists():
                try:
                    info = json.loads(meta.read_text())
                except json.JSONDecodeError:
                    info = {}
            info["recovered"] = True
            eid = self._finalise_dir(d, info)
            if eid is not None:
                ids.append(eid)
                self.log(f"recorder: recovered {eid} from {d}")
        return ids

    # ------------------------------------------------------------------ writing
    def begin(self, info: Optional[Mapping] = None) -> None:
        if self._dir is not None:
            raise RuntimeError("recorder: begin() while an episode is open; call end() first")
        pending = self.root / PENDING
        pending.mkdir(parents=True, exist_ok=True)
        self._dir = Path(tempfile.mkdtemp(dir=pending, prefix=time.strftime("%Y%m%d_%H%M%S_")))
        self._n = 0
        self._info = dict(info or {})
        self._write_meta()

    def _write_meta(self) -> None:
        tmp = self._dir / ".episode.json.tmp"
        tmp.write_text(json.dumps(self._info, indent=1, default=float) + "\n")
        os.replace(tmp, self._dir / "episode.json")

    def add(self, image: np.ndarray, proprio: np.ndarray, action: np.ndarray, stage_probs: np.ndarray) -> None:
        if self._dir is None:
            raise RuntimeError("recorder: add() before begin()")
        path = self._dir / f"tick_{self._n:06d}.npz"
        tmp = self._dir / f".tick_{self._n:06d}.tmp"
        with open(tmp, "wb") as f:
            np.savez(f, rgb=np.asarray(image, np.uint8), proprio=np.asarray(proprio, np.float32),
                     action=np.asarray(action, np.float32), stage_probs=np.asarray(stage_probs, np.float32))
        os.replace(tmp, path)
        self._n += 1

    @property
    def ticks(self) -> int:
        return self._n

    def end(self, info: Optional[Mapping] = None) -> Optional[str]:
        """Finalise the open episode into the dataset; returns its id (None if it had no ticks)."""
        if self._dir is None:
            return None
        self._info.update(info or {})
        self._write_meta()
        d, self._dir = self._dir, None
        return self._finalise_dir(d, self._info)

    def _finalise_dir(self, d: Path, info: Mapping) -> Optional[str]:
        files = sorted(d.glob("tick_*.npz"))
        if not files:
            shutil.rmtree(d, ignore_errors=True)
            return None
        rgb, proprio, action, probs = [], [], [], []
        for f in files:
            try:
                with np.load(f, allow_pickle=False) as z:
                    rgb.append(z["rgb"]), proprio.append(z["proprio"]), action.append(z["action"])
                    probs.append(z["stage_probs"])
            except (OSError, ValueError, KeyError) as e:  # a torn last file: keep what came before
                self.log(f"recorder: skipping unreadable {f.name} ({e})")
                break
        if not rgb:
            shutil.rmtree(d, ignore_errors=True)
            return None
        probs = np.stack(probs)
        labels = Labels.from_stages(np.argmax(probs, axis=1).astype(np.int32), "auto",
                                    confidence=np.clip(probs.max(axis=1), 0.0, 1.0))
        info = dict(info)
        info["predicted_stage_probs"] = probs.round(4).tolist()
        eid = self.dataset.append_episode(rgb={self.camera_name: np.stack(rgb)}, proprio=np.stack(proprio),
                                          action=np.stack(action), labels=labels, info=info)
        shutil.rmtree(d, ignore_errors=True)
        return eid
