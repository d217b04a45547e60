"""The train state pytree: step, params, EMA params, optimiser state."""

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

    def to_dict(self) -> dict:
        return {"step": self.step, "params": self.params, "ema_params": self.ema_params, "opt_state": self.opt_state}

    @staticmethod
    def from_dict(d) -> "TrainState":
        return TrainState(d["step"], d["params"], d["ema_params"], d["opt_state"])


def create_train_state(params, tx) -> TrainState:
    return TrainState(jnp.zeros((), jnp.int32), params, jax.tree.map(jnp.copy, params), tx.init(params))
