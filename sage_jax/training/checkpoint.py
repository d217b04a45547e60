"""Checkpoints (orbax; the only module that imports it).

Each step directory holds three items:
  params       inference parameters (the EMA weights, or the weights with train.ema=False): all a policy
               needs to act,
  train_state  step, params, EMA, optimiser state: all training needs to resume,
  assets       JSON: normaliser statistics, resolved config, observation/action spec, stage names.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp
from orbax.checkpoint import checkpoint_managers

from sage_jax.training.state import TrainState


class CheckpointError(RuntimeError):
    pass


class Checkpointer:
    def __init__(self, directory, *, keep: int = 3, read_only: bool = False):
        self.directory = Path(directory).absolute()
        options = ocp.CheckpointManagerOptions(
            preservation_policy=checkpoint_managers.LatestN(keep) if keep > 0 else None,
            enable_async_checkpointing=False,
            read_only=read_only,
            create=not read_only,
        )
        self._manager = ocp.CheckpointManager(self.directory, options=options)

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self._manager.all_steps())

    def save(self, step: int, state: TrainState, assets: dict) -> None:
        self._manager.save(int(step), args=ocp.args.Composite(
            params=ocp.args.StandardSave(state.inference_params),
            train_state=ocp.args.StandardSave(state.to_dict()),
            assets=ocp.args.JsonSave(assets),
        ), force=True)
        self._manager.wait_until_finished()

    def restore_train_state(self, step: int, abstract_state: TrainState) -> TrainState:
        restored = self._manager.restore(int(step), args=ocp.args.Composite(
            train_state=ocp.args.StandardRestore(abstract_state.to_dict())))
        return TrainState.from_dict(restored["train_state"])

    def restore_as_saved(self, step: int | None, item: str) -> Any:
        """One item (``params`` or ``train_state``) as it was written, NumPy arrays without a target: for
        inspecting a checkpoint."""
        step = self._resolve(step)
        return self._manager.restore(step, args=ocp.args.Composite(**{item: ocp.args.StandardRestore()}))[item]

    def restore_assets(self, step: int | None = None) -> dict:
        step = self._resolve(step)
        return self._manager.restore(step, args=ocp.args.Composite(assets=ocp.args.JsonRestore()))["assets"]

    def restore_params(self, step: int | None, abstract_params: Any) -> Any:
        step = self._resolve(step)
        return self._manager.restore(step, args=ocp.args.Composite(
            params=ocp.args.StandardRestore(abstract_params)))["params"]

    def _resolve(self, step: int | None) -> int:
        if step is None:
            step = self.latest_step()
        if step is None:
            raise CheckpointError(f"{self.directory}: no checkpoint found (expected step directories written by "
                                  f"python -m sage_jax.train)")
        if step not in self.all_steps():
            raise CheckpointError(f"{self.directory}: no checkpoint at step {step}; have {self.all_steps()}")
        return step

    def close(self):
        self._manager.close()


def abstract_like(tree):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None)), tree)


def find_checkpoint_dir(path) -> Path:
    """Accepts a training workdir (holding checkpoints/) or the checkpoints directory itself."""
    path = Path(path)
    if (path / "checkpoints").is_dir():
        return path / "checkpoints"
    if path.is_dir():
        return path
    raise CheckpointError(f"--checkpoint={path}: no such directory (expected a training workdir or its checkpoints/)")


class _QuietOrbax:
    """Drop orbax's per-save INFO chatter from the absl log (warnings and errors still pass)."""

    def filter(self, record) -> bool:
        import logging as py_logging
        return record.levelno >= py_logging.WARNING or "orbax" not in (record.pathname or "")


def quiet_orbax_logs() -> None:
    from absl import logging as absl_logging
    handler = absl_logging.get_absl_handler()
    if not any(isinstance(f, _QuietOrbax) for f in handler.filters):
        handler.addFilter(_QuietOrbax())
    import logging as py_logging
    logger = py_logging.getLogger("absl")
    if not any(isinstance(f, _QuietOrbax) for f in logger.filters):
        logger.addFilter(_QuietOrbax())


quiet_orbax_logs()
