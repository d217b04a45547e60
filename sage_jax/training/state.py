"""The train state pytree: step, params, EMA params (None with ``train.ema=False``), optimiser state."""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class TrainState:
    step: jax.Array
    params: Any
    ema_params: Any
    opt_state: Any

    @property
    def inference_params(self):
        """What a policy acts with: the EMA weights, or the trained weights themselves when there is no EMA."""
        return self.params if self.ema_params is None else self.ema_params

    def to_dict(self) -> dict:
        d = {"step": self.step, "params": self.params, "opt_state": self.opt_state}
        if self.ema_params is not None:
            d["ema_params"] = self.ema_params
        return d

    @staticmethod
    def from_dict(d) -> "TrainState":
        return TrainState(d["step"], d["params"], d.get("ema_params"), d["opt_state"])


def create_train_state(params, tx, ema: bool = True) -> TrainState:
    """A fresh state; ``ema=False`` keeps no EMA copy of the weights (one model's worth of memory less)."""
    ema_params = jax.tree.map(jnp.copy, params) if ema else None
    return TrainState(jnp.zeros((), jnp.int32), params, ema_params, tx.init(params))
