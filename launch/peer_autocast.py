"""The peer benchmark (shared/bench/peer_lerobot_dp.py, LeRobot's DiffusionPolicy) with its training forward
pass under ``torch.autocast("cpu", dtype=torch.bfloat16)``: PyTorch's own mixed precision, the counterpart of
sage_jax's ``model.matmul_dtype="bfloat16"``, so that the two mixed-precision recipes can be compared as
well as the two float32 ones. The peer script is imported unchanged; only ``DiffusionPolicy.forward`` (the
training loss) is wrapped, so its inference numbers stay float32. Run by launch/bench_core.sh:

    PEER_PYTHON launch/peer_autocast.py PEER_SCRIPT [the peer script's arguments]
"""

import importlib.util
import sys

import torch


def main():
    path, args = sys.argv[1], sys.argv[2:]
    spec = importlib.util.spec_from_file_location("peer_lerobot_dp", path)
    peer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(peer)
    forward = peer.DiffusionPolicy.forward

    def autocast_forward(self, *a, **k):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return forward(self, *a, **k)

    peer.DiffusionPolicy.forward = autocast_forward
    sys.argv = [path] + args
    peer.main()


if __name__ == "__main__":
    main()
