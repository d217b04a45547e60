#!/usr/bin/env bash
# Multi-host data-parallel training under SLURM (one process per node; each sees its local devices).
#
#   sbatch --nodes=4 --ntasks-per-node=1 --gpus-per-node=8 launch/slurm_train.sh \
#       configs/sim_gpu.py runs/push_buttons_gpu --config.dataset=/data/push_buttons_96
#
# Every process runs the same command; process 0 (the first node) is the coordinator. The global batch
# (train.batch_size) is split over all devices of all hosts; each host loads only its slice. Checkpoints
# go to WORKDIR, which must be on a filesystem every node sees. Rerun the same sbatch line to resume.
set -euo pipefail
CONFIG=${1:?usage: slurm_train.sh CONFIG WORKDIR [--config.x=y ...]}
WORKDIR=${2:?usage: slurm_train.sh CONFIG WORKDIR [--config.x=y ...]}
shift 2
PORT=${SAGE_JAX_PORT:-12355}
HEAD=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
srun --kill-on-bad-exit=1 bash -c "
  python -m sage_jax.train --config '$CONFIG' --workdir '$WORKDIR' \
    --coordinator_address='$HEAD:$PORT' --num_processes=\$SLURM_NTASKS --process_id=\$SLURM_PROCID $*
"
