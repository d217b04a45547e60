"""The safety layer: faults, limits, and the checks applied to every target before it reaches the arm.

Every fault is a :class:`RuntimeFault` with a ``kind`` (one of :data:`FAULT_EXIT_CODES`) and a
message that says what happened and what to do; the runner maps the kind to the process exit code.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from sage_jax.runtime import interpolation

# fault kind -> process exit code (0 is a clean finish, 2 is a flag/config error)
FAULT_EXIT_CODES = {
    "config": 2,
    "connection_lost": 3,
    "protective_stop": 4,
    "emergency_stop": 5,
    "camera_stale": 6,
    "inference_over_budget": 7,
    "non_finite_target": 8,
    "out_of_workspace": 9,
    "command_failed": 10,
    "program_stopped": 11,
    "exception": 12,
    "sigint": 130,
    "sigterm": 143,
}


class RuntimeFault(Exception):
    """A reason to stop the arm. ``kind`` selects the exit code."""

    def __init__(self, kind: str, message: str):
        if kind not in FAULT_EXIT_CODES:
            raise ValueError(f"unknown fault kind {kind!r}, expected one of {sorted(FAULT_EXIT_CODES)}")
        super().__init__(message)
        self.kind = kind
        self.message = message

    @property
    def exit_code(self) -> int:
        return FAULT_EXIT_CODES[self.kind]

    def __str__(self) -> str:
        return f"[{self.kind}] {self.message}"


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    """Workspace box (base frame, m), speed caps and gripper range.

    A target outside the box by at most ``workspace_tolerance`` (m) is clamped into it; a target
    further out is a fault (``out_of_workspace``): the policy is asking for something it never saw.
    """

    workspace_low: tuple[float, float, float]
    workspace_high: tuple[float, float, float]
    max_pos_speed: float = 0.25  # m/s
    max_rot_speed: float = 0.6  # rad/s
    workspace_tolerance: float = 0.05  # m
    gripper_min: float = 0.0
    gripper_max: float = 0.1

    def __post_init__(self):
        lo, hi = np.asarray(self.workspace_low, float), np.asarray(self.workspace_high, float)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError(f"workspace_low/workspace_high must be 3 numbers (x y z in m), got {self.workspace_low}, "
                             f"{self.workspace_high}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError(f"workspace box must be finite with low < high per axis, got low={lo.tolist()} "
                             f"high={hi.tolist()}")
        for name in ("max_pos_speed", "max_rot_speed"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")
        if not (self.workspace_tolerance >= 0):
            raise ValueError(f"workspace_tolerance must be >= 0, got {self.workspace_tolerance}")
        if not (self.gripper_min <= self.gripper_max):
            raise ValueError(f"gripper_min must be <= gripper_max, got {self.gripper_min} > {self.gripper_max}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_mapping(d: Mapping, where: str) -> "SafetyLimits":
        fields = {f.name for f in dataclasses.fields(SafetyLimits)}
        unknown = set(d) - fields
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}, expected some of {sorted(fields)}")
        for key in ("workspace_low", "workspace_high"):
            if key not in d:
                raise ValueError(f"{where}: missing key '{key}' (3 numbers, metres, robot base frame)")
        kw = dict(d)
        kw["workspace_low"] = tuple(float(v) for v in kw["workspace_low"])
        kw["workspace_high"] = tuple(float(v) for v in kw["workspace_high"])
        return SafetyLimits(**kw)


RUNTIME_CONFIG_FILE = "runtime.json"


def load_checkpoint_limits(checkpoint_dir) -> SafetyLimits | None:
    """Limits stored with a checkpoint: ``DIR/runtime.json`` key ``safety`` (see SafetyLimits fields)."""
    path = Path(checkpoint_dir) / RUNTIME_CONFIG_FILE
    if not path.exists():
        return None
    try:
        cfg = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    if "safety" not in cfg:
        raise ValueError(f"{path}: missing key 'safety'")
    return SafetyLimits.from_mapping(cfg["safety"], f"{path} key 'safety'")


def check_finite(pose, where: str) -> np.ndarray:
    pose = np.asarray(pose, np.float64)
    if pose.shape != (7,):
        raise RuntimeFault("non_finite_target", f"{where}: target has shape {pose.shape}, expected (7,) "
                                                "(xyz, axis-angle, gripper width)")
    if not np.all(np.isfinite(pose)):
        raise RuntimeFault("non_finite_target", f"{where}: target {np.array2string(pose, precision=4)} is not "
                                                "finite; refusing to send it")
    return pose


def clamp_to_workspace(pose, limits: SafetyLimits, where: str) -> np.ndarray:
    """Finite check, then clamp xyz into the box (fault beyond the tolerance) and the gripper into range."""
    pose = check_finite(pose, where).copy()
    lo, hi = np.asarray(limits.workspace_low), np.asarray(limits.workspace_high)
    excess = np.maximum(lo - pose[:3], 0) + np.maximum(pose[:3] - hi, 0)
    if np.max(excess) > limits.workspace_tolerance:
        raise RuntimeFault("out_of_workspace",
                           f"{where}: target xyz {np.round(pose[:3], 4).tolist()} is {np.max(excess):.3f} m outside the "
                           f"workspace box low={list(limits.workspace_low)} high={list(limits.workspace_high)} "
                           f"(tolerance {limits.workspace_tolerance} m); set --workspace_low/--workspace_high or "
                           f"'safety' in {RUNTIME_CONFIG_FILE} of the checkpoint if the box is wrong")
    pose[:3] = np.clip(pose[:3], lo, hi)
    pose[6] = float(np.clip(pose[6], limits.gripper_min, limits.gripper_max))
    return pose


def clamp_step(prev, target, dt: float, limits: SafetyLimits, slack: float = 1.05) -> np.ndarray:
    """Limit the move from ``prev`` to ``target`` in one servo period to the speed caps."""
    prev = np.asarray(prev, np.float64)
    target = np.asarray(target, np.float64)
    need = interpolation.min_duration(prev, target, limits.max_pos_speed * slack, limits.max_rot_speed * slack)
    if need <= dt or need == 0:
        return target
    out = interpolation.interpolate_pose(prev, target, dt / need)
    out[6] = target[6]
    return out


def parse_floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    parts = text.replace(",", " ").split()
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise ValueError(f"--{flag}: expected {n} numbers separated by spaces or commas, got {text!r}")
    return vals


def merge_limits(base: SafetyLimits | None, *, workspace_low: Sequence[float] | None = None,
                 workspace_high: Sequence[float] | None = None, **overrides) -> SafetyLimits:
    """Flags override the checkpoint's limits; a box must come from one of them."""
    kw = base.to_json() if base is not None else {}
    if workspace_low is not None:
        kw["workspace_low"] = tuple(workspace_low)
    if workspace_high is not None:
        kw["workspace_high"] = tuple(workspace_high)
    for k, v in overrides.items():
        if v is not None:
            kw[k] = v
    if "workspace_low" not in kw or "workspace_high" not in kw:
        raise ValueError("no workspace box: pass --workspace_low and --workspace_high (x y z in m, base frame) or put "
                         f"'safety': {{'workspace_low': [...], 'workspace_high': [...]}} in the checkpoint's "
                         f"{RUNTIME_CONFIG_FILE}")
    return SafetyLimits(**kw)
