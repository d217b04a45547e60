"""Min-max normaliser to [-1, 1] (DESIGN §5), saved with the checkpoint as JSON.

Model-space vectors are pose (+ 6-D rotation) + gripper. Dimensions marked
``identity`` (the 6-D rotation, already in [-1, 1]) are left as they are; a dimension
whose range is below ``range_eps`` (1e-4) is only centred, never blown up.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class MinMaxNormalizer:
    low: np.ndarray
    high: np.ndarray
    identity: np.ndarray  # bool mask of dims left untouched
    range_eps: float = 1e-4

    @staticmethod
    def fit(data, identity=None, range_eps: float = 1e-4) -> "MinMaxNormalizer":
        data = np.asarray(data, np.float64).reshape(-1, np.shape(data)[-1])
        ident = np.zeros(data.shape[-1], bool) if identity is None else np.asarray(identity, bool)
        return MinMaxNormalizer(data.min(0), data.max(0), ident, range_eps)

    def _scale_offset(self):
        span = self.high - self.low
        tiny = span < self.range_eps
        scale = np.where(tiny, 1.0, 2.0 / np.where(tiny, 1.0, span))
        offset = np.where(tiny, -(self.high + self.low) / 2, -1.0 - self.low * scale)
        scale = np.where(self.identity, 1.0, scale)
        offset = np.where(self.identity, 0.0, offset)
        return scale, offset

    def normalize(self, x):
        scale, offset = self._scale_offset()
        return (np.asarray(x, np.float64) * scale + offset).astype(np.float32)

    def unnormalize(self, y):
        scale, offset = self._scale_offset()
        return ((np.asarray(y, np.float64) - offset) / scale).astype(np.float32)

    def to_json(self) -> dict:
        return {"low": self.low.tolist(), "high": self.high.tolist(), "identity": self.identity.tolist(),
                "range_eps": self.range_eps}

    @staticmethod
    def from_json(d) -> "MinMaxNormalizer":
        return MinMaxNormalizer(np.asarray(d["low"], np.float64), np.asarray(d["high"], np.float64),
                                np.asarray(d["identity"], bool), float(d["range_eps"]))
