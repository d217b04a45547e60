"""Train SAGE (or the Diffusion Policy baseline with --config.model.use_state=False).

    python -m sage_jax.train --config configs/sim_cpu.py:task=push_buttons --workdir runs/push_buttons \
        --config.dataset=data/push_buttons

Rerun the same command to continue from the last checkpoint.
"""

from __future__ import annotations

import os

from absl import app, flags, logging
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file("config", None, "Config file (configs/*.py[:args]).", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for checkpoints, metrics and the resolved config.")
_COORDINATOR = flags.DEFINE_string("coordinator_address", None,
                                   "host:port of process 0 for multi-host training (jax.distributed).")
_NUM_PROCESSES = flags.DEFINE_integer("num_processes", None, "Number of processes (multi-host).")
_PROCESS_ID = flags.DEFINE_integer("process_id", None, "This process's id (multi-host).")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    import jax
    if _COORDINATOR.value or os.environ.get("SAGE_JAX_DISTRIBUTED"):
        # Collectives between CPU devices of different processes go through gloo (harmless on GPU hosts).
        # Nothing here may touch the backend before initialize().
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator_address=_COORDINATOR.value, num_processes=_NUM_PROCESSES.value,
                                   process_id=_PROCESS_ID.value)
        logging.info("jax.distributed: process %d of %d", jax.process_index(), jax.process_count())
    from sage_jax.training.loop import train_and_evaluate
    result = train_and_evaluate(_CONFIG.value, _WORKDIR.value)
    print({k: v for k, v in result.items()})


if __name__ == "__main__":
    app.run(main)
