"""Stage boundaries <-> per-frame labels, and `label import` from CSV/JSON files.

A boundary list says where each stage segment starts: ``[(frame, stage), ...]`` with the
first frame 0 and frames strictly increasing; stage ``s`` runs from its frame up to the
next boundary. Files (for scripted use)::

    CSV   episode,frame,stage            one row per segment start; stage is an id or a stage name
          episode_000003,0,0
          episode_000003,41,1
    JSON  {"episode_000003": [[0, 0], [41, 1]], "7": [{"frame": 0, "stage": "red_1"}, ...]}
          (episodes by id or index; the same object may sit under a top-level "episodes" key)

`import_boundaries` checks every episode of a file before it writes any label, so a bad
file (unknown episode, frame out of range, stage outside [0, K)) changes nothing.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from sage_jax.data.dataset import Dataset, Labels


class BoundaryError(ValueError):
    """A boundary file or list that cannot become labels; the message names file, episode and value."""


def boundaries_from_stages(stage) -> list[tuple[int, int]]:
    stage = np.asarray(stage)
    starts = np.concatenate([[0], np.flatnonzero(stage[1:] != stage[:-1]) + 1]) if stage.size else []
    return [(int(t), int(stage[t])) for t in starts]


def jitter_boundaries(boundaries: Sequence[tuple[int, int]], length: int, std_frames: float,
                      rng: np.random.Generator) -> list[tuple[int, int]]:
    """Each boundary but the first (frame 0) moved by round(N(0, std_frames)) frames, as a person
    scrubbing frames would misplace it, then clipped so every segment keeps at least one frame
    (the order of stages and the episode's length are unchanged)."""
    frames = [int(f) for f, _ in boundaries]
    out = list(frames)
    for j in range(1, len(frames)):
        lo = out[j - 1] + 1  # after the (already moved) previous boundary
        hi = length - (len(frames) - j)  # room for the segments still to come
        out[j] = int(np.clip(frames[j] + round(float(rng.normal(0.0, std_frames))), lo, hi))
    return [(f, int(s)) for f, (_, s) in zip(out, boundaries)]


def stages_from_boundaries(boundaries: Sequence[tuple[int, int]], length: int, num_stages: int,
                           where: str = "") -> np.ndarray:
    """Validate ``boundaries`` and expand them to stage ids int32 [length]."""
    prefix = f"{where}: " if where else ""
    if not boundaries:
        raise BoundaryError(f"{prefix}no boundaries given (expected at least [0, stage])")
    frames = [int(f) for f, _ in boundaries]
    stages = [int(s) for _, s in boundaries]
    if frames[0] != 0:
        raise BoundaryError(f"{prefix}the first segment starts at frame {frames[0]}, expected 0")
    for f in frames:
        if not 0 <= f < length:
            raise BoundaryError(f"{prefix}frame {f} is out of range [0, {length})")
    if any(b <= a for a, b in zip(frames, frames[1:])):
        raise BoundaryError(f"{prefix}boundary frames must be strictly increasing, got {frames}")
    for s in stages:
        if not 0 <= s < num_stages:
            raise BoundaryError(f"{prefix}stage id {s} is outside [0, {num_stages})")
    out = np.empty(length, np.int32)
    for (f, s), nxt in zip(zip(frames, stages), frames[1:] + [length]):
        out[f:nxt] = s
    return out


def _stage_id(value, stage_names: Sequence[str], where: str) -> int:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    text = str(value).strip()
    if text in stage_names:
        return list(stage_names).index(text)
    try:
        return int(text)
    except ValueError:
        raise BoundaryError(f"{where}: stage {value!r} is neither an integer id nor one of "
                            f"{list(stage_names)}") from None


def _frame(value, where: str) -> int:
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise BoundaryError(f"{where}: frame {value!r} is not an integer") from None
    if f != int(f):
        raise BoundaryError(f"{where}: frame {value!r} is not an integer")
    return int(f)


def read_boundary_file(path, stage_names: Sequence[str]) -> dict[str, list[tuple[int, int]]]:
    """Parse a CSV or JSON boundary file -> {episode key (id or index as text): [(frame, stage)]}."""
    path = Path(path)
    if not path.exists():
        raise BoundaryError(f"{path}: no such file")
    out: dict[str, list[tuple[int, int]]] = {}
    if path.suffix.lower() == ".csv":
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            need = {"episode", "frame", "stage"}
            if reader.fieldnames is None or not need <= {h.strip() for h in reader.fieldnames}:
                raise BoundaryError(f"{path}: expected a header with columns episode,frame,stage; "
                                    f"got {reader.fieldnames}")
            for n, row in enumerate(reader, start=2):
                row = {k.strip(): v for k, v in row.items() if k is not None}
                where = f"{path} line {n}"
                out.setdefault(row["episode"].strip(), []).append(
                    (_frame(row["frame"], where), _stage_id(row["stage"], stage_names, where)))
        for key in out:
            out[key].sort()
    elif path.suffix.lower() == ".json":
        try:
            obj = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise BoundaryError(f"{path}: not valid JSON ({e})") from e
        if isinstance(obj, dict) and isinstance(obj.get("episodes"), dict):
            obj = obj["episodes"]
        if not isinstance(obj, dict):
            raise BoundaryError(f"{path}: expected an object mapping episode -> boundary list")
        for key, items in obj.items():
            where = f"{path} episode {key!r}"
            if not isinstance(items, list):
                raise BoundaryError(f"{where}: expected a list of [frame, stage] pairs")
            pairs = []
            for item in items:
                if isinstance(item, dict) and "frame" in item and "stage" in item:
                    f, s = item["frame"], item["stage"]
                elif isinstance(item, (list, tuple)) and len(item) == 2:
                    f, s = item
                else:
                    raise BoundaryError(f"{where}: entry {item!r} is not [frame, stage] or {{frame, stage}}")
                pairs.append((_frame(f, where), _stage_id(s, stage_names, where)))
            out[str(key)] = pairs
    else:
        raise BoundaryError(f"{path}: unknown file type {path.suffix!r}; expected .csv or .json")
    if not out:
        raise BoundaryError(f"{path}: names no episode")
    return out


def resolve_episode(dataset: Dataset, key: str, where: str) -> int:
    ids = dataset.episode_ids
    if key in ids:
        return ids.index(key)
    if key.isdigit() and int(key) < len(dataset):
        return int(key)
    raise BoundaryError(f"{where}: episode {key!r} is not in {dataset.root} "
                        f"(expected an id like {ids[0] if ids else 'episode_000000'} or an index < {len(dataset)})")


def labels_for(dataset: Dataset, boundaries: Mapping[str, Sequence[tuple[int, int]]],
               where: str = "") -> dict[int, np.ndarray]:
    """Validate every episode's boundaries against ``dataset``; {episode index: stages [T]}."""
    out = {}
    for key, pairs in boundaries.items():
        w = f"{where} episode {key!r}" if where else f"episode {key!r}"
        i = resolve_episode(dataset, str(key), w)
        if i in out:
            raise BoundaryError(f"{w}: episode given twice")
        out[i] = stages_from_boundaries(pairs, dataset.lengths[i], dataset.num_stages, w)
    return out


def write_manual(dataset: Dataset, stages: Mapping[int, np.ndarray], source: str = "manual") -> list[int]:
    """Write already validated per-frame stages as ``source`` labels (confidence 1)."""
    written = []
    for i, stage in stages.items():
        if dataset.write_labels(i, Labels.from_stages(stage, source), overwrite_manual=True):
            written.append(int(i))
    return written


def import_boundaries(dataset: Dataset, path) -> list[int]:
    """`label import`: validate the whole file, then write manual labels. Returns the episodes written."""
    stages = labels_for(dataset, read_boundary_file(path, dataset.stage_names), str(path))
    return write_manual(dataset, stages)
