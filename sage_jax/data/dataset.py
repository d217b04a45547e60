"""Episodes on disk (DESIGN §3): an appendable, lazily loaded dataset directory.

Layout of a dataset directory::

    DIR/
      manifest.json                 # human-readable: format, task, fps, stage names, specs, episode list
      episodes/episode_000000/
        rgb_camera0.npy             # uint8 [T, H, W, 3]   (memory-mapped on load)
        proprio.npy                 # float32 [T, P]        TCP xyz (3), axis-angle (3), gripper width (1)
        action.npy                  # float32 [T, A]        target TCP pose + gripper width, base frame
        action_weight.npy           # optional float32 [T]  weight of each action in the denoiser's loss
        info.json                   # free-form per-episode metadata (seed, success, ...)
      labels/episode_000000.npz     # stage int32 [T] (-1 = unlabeled), confidence float32 [T], source str

Labels live apart from frames so relabeling never rewrites images.  Every file is
written to a temporary name and renamed into place, and the manifest is rewritten
atomically after each episode, so a crash never leaves a half-written episode
listed.  ``action_weight`` (absent = 1 everywhere) marks recorded actions that are not the
demonstration's (0): the simulated expert's missed attempts (`sage_jax.sim.perturb.NearMiss`), whose
frames still train the state transition; ``train.skip_missed_actions`` leaves them out of the
denoiser's loss.  Nothing here uses pickle: arrays are ``.npy``/``.npz`` loaded with
``allow_pickle=False``; metadata is JSON.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

FORMAT = "sage_jax.dataset/1"
LABEL_SOURCES = ("manual", "auto", "sim")


class DatasetError(ValueError):
    """Corrupt or inconsistent dataset content; the message names file/episode and key."""


@dataclasses.dataclass(frozen=True)
class Episode:
    """One demonstration, time axis first. Arrays may be read-only memory maps."""

    episode_id: str
    rgb: Mapping[str, np.ndarray]  # camera name -> uint8 [T, H, W, 3]
    proprio: np.ndarray  # float32 [T, P]
    action: np.ndarray  # float32 [T, A]
    info: Mapping[str, Any]
    action_weight: np.ndarray | None = None  # float32 [T] in [0, 1]; None = 1 everywhere

    @property
    def length(self) -> int:
        return int(self.action.shape[0])

    def action_weights(self) -> np.ndarray:
        """``action_weight``, or ones where the episode has none."""
        if self.action_weight is None:
            return np.ones(self.length, np.float32)
        return np.asarray(self.action_weight, np.float32)


@dataclasses.dataclass(frozen=True)
class Labels:
    """Stage labels of one episode: ``stage`` in [0, K) or -1, ``confidence`` in [0, 1]."""

    stage: np.ndarray  # int32 [T]
    source: str  # manual | auto | sim
    confidence: np.ndarray  # float32 [T]

    @staticmethod
    def from_stages(stage, source: str, confidence=None) -> "Labels":
        stage = np.asarray(stage, np.int32)
        if confidence is None:
            confidence = np.where(stage >= 0, 1.0, 0.0).astype(np.float32)
        return Labels(stage, source, np.asarray(confidence, np.float32))


def _write_json_atomic(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _save_npy_atomic(path: Path, array: np.ndarray) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".npy")
    with os.fdopen(fd, "wb") as f:
        np.save(f, np.ascontiguousarray(array), allow_pickle=False)
    os.replace(tmp, path)


def _check_array(where: str, key: str, array, dtype, ndim: int, length: int | None = None,
                 trailing: Sequence[int] | None = None) -> np.ndarray:
    array = np.asarray(array)
    if array.dtype != np.dtype(dtype):
        if np.dtype(dtype) == np.float32 and np.issubdtype(array.dtype, np.floating):
            array = array.astype(np.float32)
        elif np.dtype(dtype) == np.int32 and np.issubdtype(array.dtype, np.integer):
            array = array.astype(np.int32)
        else:
            raise DatasetError(f"{where}: key '{key}' has dtype {array.dtype}, expected {np.dtype(dtype)}")
    if array.ndim != ndim:
        raise DatasetError(f"{where}: key '{key}' has shape {array.shape}, expected {ndim} dimensions")
    if length is not None and array.shape[0] != length:
        raise DatasetError(f"{where}: key '{key}' has {array.shape[0]} frames, expected {length}")
    if trailing is not None and tuple(array.shape[1:]) != tuple(trailing):
        raise DatasetError(f"{where}: key '{key}' has shape {array.shape}, expected [T, {', '.join(map(str, trailing))}]")
    if np.issubdtype(array.dtype, np.floating) and not np.all(np.isfinite(array)):
        bad = int(np.argwhere(~np.isfinite(array).reshape(array.shape[0], -1).all(axis=1))[0, 0])
        raise DatasetError(f"{where}: key '{key}' holds NaN or Inf (first at frame {bad})")
    return array


def _check_weight(where: str, weight, length: int) -> np.ndarray:
    weight = _check_array(where, "action_weight", weight, np.float32, 1, length)
    if weight.size and (weight.min() < 0 or weight.max() > 1):
        t = int(np.argmax((weight < 0) | (weight > 1)))
        raise DatasetError(f"{where}: key 'action_weight' holds {float(weight[t])} at frame {t}, expected a "
                           f"weight in [0, 1]")
    return weight


class Dataset:
    """A dataset directory. Create with :meth:`create`, open with :meth:`open`."""

    def __init__(self, root: Path, manifest: dict):
        self.root = Path(root)
        self._manifest = manifest

    # ------------------------------------------------------------------ creation / opening
    @classmethod
    def create(cls, root, *, task: str, fps: float, stage_names: Sequence[str],
               cameras: Mapping[str, Sequence[int]], proprio_dim: int = 7, action_dim: int = 7,
               metadata: Mapping[str, Any] | None = None, exist_ok: bool = False) -> "Dataset":
        """Create an empty dataset. ``cameras`` maps name -> (H, W)."""
        root = Path(root)
        if (root / "manifest.json").exists():
            if exist_ok:
                return cls.open(root)
            raise DatasetError(f"{root}: a dataset already exists here (manifest.json); refusing to overwrite it")
        if not stage_names:
            raise DatasetError(f"{root}: stage_names must name at least one stage")
        manifest = {
            "format": FORMAT,
            "task": str(task),
            "fps": float(fps),
            "stage_names": [str(s) for s in stage_names],
            "cameras": {str(k): [int(v[0]), int(v[1]), 3] for k, v in cameras.items()},
            "proprio_dim": int(proprio_dim),
            "action_dim": int(action_dim),
            "proprio_layout": "tcp_xyz(3) axis_angle(3) gripper_width(1)",
            "action_layout": "target tcp_xyz(3) axis_angle(3) gripper_width(1), absolute, base frame",
            "metadata": dict(metadata or {}),
            "episodes": [],
        }
        (root / "episodes").mkdir(parents=True, exist_ok=True)
        (root / "labels").mkdir(parents=True, exist_ok=True)
        _write_json_atomic(root / "manifest.json", manifest)
        return cls(root, manifest)

    @classmethod
    def open(cls, root) -> "Dataset":
        root = Path(root)
        path = root / "manifest.json"
        if not path.exists():
            raise DatasetError(f"{root}: not a sage_jax dataset (no manifest.json)")
        try:
            manifest = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"{path}: not valid JSON ({e})") from e
        for key in ("format", "task", "fps", "stage_names", "cameras", "proprio_dim", "action_dim", "episodes"):
            if key not in manifest:
                raise DatasetError(f"{path}: missing key '{key}'")
        if manifest["format"] != FORMAT:
            raise DatasetError(f"{path}: key 'format' is {manifest['format']!r}, expected {FORMAT!r}")
        return cls(root, manifest)

    # ------------------------------------------------------------------ properties
    @property
    def manifest(self) -> dict:
        return self._manifest

    @property
    def task(self) -> str:
        return self._manifest["task"]

    @property
    def fps(self) -> float:
        return float(self._manifest["fps"])

    @property
    def stage_names(self) -> list[str]:
        return list(self._manifest["stage_names"])

    @property
    def num_stages(self) -> int:
        return len(self._manifest["stage_names"])

    @property
    def cameras(self) -> dict[str, tuple[int, int, int]]:
        return {k: tuple(v) for k, v in self._manifest["cameras"].items()}

    @property
    def proprio_dim(self) -> int:
        return int(self._manifest["proprio_dim"])

    @property
    def action_dim(self) -> int:
        return int(self._manifest["action_dim"])

    @property
    def episode_ids(self) -> list[str]:
        return [e["id"] for e in self._manifest["episodes"]]

    @property
    def lengths(self) -> list[int]:
        return [int(e["length"]) for e in self._manifest["episodes"]]

    def __len__(self) -> int:
        return len(self._manifest["episodes"])

    def index_of(self, episode: int | str) -> int:
        if isinstance(episode, (int, np.integer)):
            if not 0 <= int(episode) < len(self):
                raise DatasetError(f"{self.root}: episode index {episode} out of range [0, {len(self)})")
            return int(episode)
        ids = self.episode_ids
        if episode not in ids:
            raise DatasetError(f"{self.root}: no episode named {episode!r}")
        return ids.index(episode)

    def _episode_dir(self, i: int) -> Path:
        return self.root / "episodes" / self._manifest["episodes"][i]["id"]

    # ------------------------------------------------------------------ writing
    def append_episode(self, *, rgb: Mapping[str, np.ndarray], proprio, action, labels: Labels | None = None,
                       info: Mapping[str, Any] | None = None, action_weight=None) -> str:
        """Validate and append one episode (and optionally its labels and action weights). Returns its id."""
        i = len(self)
        episode_id = f"episode_{i:06d}"
        where = f"{self.root} episode {episode_id}"
        action = _check_array(where, "action", action, np.float32, 2, trailing=[self.action_dim])
        T = action.shape[0]
        if T == 0:
            raise DatasetError(f"{where}: episode is empty (0 frames)")
        proprio = _check_array(where, "proprio", proprio, np.float32, 2, T, [self.proprio_dim])
        missing = set(self.cameras) - set(rgb)
        if missing:
            raise DatasetError(f"{where}: missing key 'rgb/{sorted(missing)[0]}'")
        checked_rgb = {}
        for cam, shape in self.cameras.items():
            checked_rgb[cam] = _check_array(where, f"rgb/{cam}", rgb[cam], np.uint8, 4, T, shape)
        if labels is not None:
            self._check_labels(where, labels, T)
        if action_weight is not None:
            action_weight = _check_weight(where, action_weight, T)
        tmp = Path(tempfile.mkdtemp(dir=self.root / "episodes", prefix=f".{episode_id}."))
        try:
            for cam, frames in checked_rgb.items():
                np.save(tmp / f"rgb_{cam}.npy", frames, allow_pickle=False)
            np.save(tmp / "proprio.npy", proprio, allow_pickle=False)
            np.save(tmp / "action.npy", action, allow_pickle=False)
            if action_weight is not None:
                np.save(tmp / "action_weight.npy", action_weight, allow_pickle=False)
            (tmp / "info.json").write_text(json.dumps(dict(info or {}), indent=1, default=_json_default) + "\n")
            final = self.root / "episodes" / episode_id
            if final.exists():  # left by a crash before the manifest was updated
                shutil.rmtree(final)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if labels is not None:
            self._save_labels(episode_id, labels)
        self._manifest["episodes"].append({"id": episode_id, "length": int(T)})
        _write_json_atomic(self.root / "manifest.json", self._manifest)
        return episode_id

    def _check_labels(self, where: str, labels: Labels, T: int) -> None:
        if labels.source not in LABEL_SOURCES:
            raise DatasetError(f"{where}: label source {labels.source!r} is not one of {LABEL_SOURCES}")
        stage = np.asarray(labels.stage)
        if stage.shape != (T,):
            raise DatasetError(f"{where}: key 'stage' has shape {stage.shape}, expected ({T},)")
        if not np.issubdtype(stage.dtype, np.integer):
            raise DatasetError(f"{where}: key 'stage' has dtype {stage.dtype}, expected an integer type")
        bad = (stage < -1) | (stage >= self.num_stages)
        if bad.any():
            t = int(np.argmax(bad))
            raise DatasetError(f"{where}: key 'stage' holds {int(stage[t])} at frame {t}, "
                               f"expected -1 (unlabeled) or a stage id in [0, {self.num_stages})")
        conf = np.asarray(labels.confidence)
        if conf.shape != (T,):
            raise DatasetError(f"{where}: key 'confidence' has shape {conf.shape}, expected ({T},)")
        if not np.all(np.isfinite(conf)) or conf.min(initial=0) < 0 or conf.max(initial=0) > 1:
            raise DatasetError(f"{where}: key 'confidence' must be finite and within [0, 1]")

    def _save_labels(self, episode_id: str, labels: Labels) -> None:
        path = self.root / "labels" / f"{episode_id}.npz"
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{episode_id}.", suffix=".npz")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, stage=np.asarray(labels.stage, np.int32), confidence=np.asarray(labels.confidence, np.float32),
                     source=np.array(labels.source))
        os.replace(tmp, path)

    def write_labels(self, episode: int | str, labels: Labels, *, overwrite_manual: bool = False) -> bool:
        """Store labels for one episode. Manual labels are kept unless ``overwrite_manual``.

        Returns True if written, False if skipped because manual labels exist.
        """
        i = self.index_of(episode)
        episode_id = self.episode_ids[i]
        self._check_labels(f"{self.root} episode {episode_id}", labels, self.lengths[i])
        existing = self.read_labels(i)
        if existing is not None and existing.source == "manual" and labels.source != "manual" and not overwrite_manual:
            return False
        self._save_labels(episode_id, labels)
        return True

    # ------------------------------------------------------------------ reading
    def load_episode(self, episode: int | str, *, mmap: bool = True) -> Episode:
        i = self.index_of(episode)
        d = self._episode_dir(i)
        episode_id = self.episode_ids[i]
        T = self.lengths[i]
        where = f"{d}"
        mode = "r" if mmap else None

        def load(name: str, key: str):
            path = d / name
            if not path.exists():
                raise DatasetError(f"{where}: missing key '{key}' (no file {name})")
            try:
                return np.load(path, mmap_mode=mode, allow_pickle=False)
            except ValueError as e:
                raise DatasetError(f"{path}: unreadable array for key '{key}' ({e})") from e

        action = load("action.npy", "action")
        proprio = load("proprio.npy", "proprio")
        rgb = {cam: load(f"rgb_{cam}.npy", f"rgb/{cam}") for cam in self.cameras}
        # Cheap structural checks (shape/dtype) on every load; value checks are done at append time
        # and by `validate()`.
        weight = load("action_weight.npy", "action_weight") if (d / "action_weight.npy").exists() else None
        for key, arr, dtype, trailing in [("action", action, np.float32, [self.action_dim]),
                                          ("proprio", proprio, np.float32, [self.proprio_dim])] + [
                (f"rgb/{c}", rgb[c], np.uint8, list(self.cameras[c])) for c in self.cameras] + (
                [] if weight is None else [("action_weight", weight, np.float32, [])]):
            if arr.dtype != dtype or arr.shape[0] != T or list(arr.shape[1:]) != list(trailing):
                raise DatasetError(f"{where}: key '{key}' is {arr.dtype}{list(arr.shape)}, "
                                   f"expected {np.dtype(dtype)}[{', '.join(map(str, [T, *trailing]))}]")
        info_path = d / "info.json"
        info = json.loads(info_path.read_text()) if info_path.exists() else {}
        return Episode(episode_id, rgb, proprio, action, info, weight)

    def read_labels(self, episode: int | str) -> Labels | None:
        i = self.index_of(episode)
        episode_id = self.episode_ids[i]
        path = self.root / "labels" / f"{episode_id}.npz"
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                labels = Labels(z["stage"].astype(np.int32), str(z["source"]), z["confidence"].astype(np.float32))
        except (ValueError, KeyError, OSError) as e:
            raise DatasetError(f"{path}: unreadable labels ({e})") from e
        self._check_labels(str(path), labels, self.lengths[i])
        return labels

    def labeled_mask(self) -> np.ndarray:
        """Boolean [num_episodes]: True where every frame has a stage label."""
        out = np.zeros(len(self), bool)
        for i in range(len(self)):
            lab = self.read_labels(i)
            out[i] = lab is not None and bool(np.all(lab.stage >= 0))
        return out

    def validate(self) -> None:
        """Full value check of every episode (NaN, ranges). Raises DatasetError naming episode and key."""
        for i in range(len(self)):
            ep = self.load_episode(i)
            where = f"{self.root} episode {ep.episode_id}"
            _check_array(where, "action", ep.action, np.float32, 2, ep.length, [self.action_dim])
            _check_array(where, "proprio", ep.proprio, np.float32, 2, ep.length, [self.proprio_dim])
            if ep.action_weight is not None:
                _check_weight(where, ep.action_weight, ep.length)
            self.read_labels(i)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.load_episode(i)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
