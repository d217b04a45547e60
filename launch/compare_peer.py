"""Add the peer's numbers and the ratios to bench_core.json (run by launch/bench_core.sh).

    python launch/compare_peer.py bench_core.json bench_peer.json
"""

import json
import sys
from pathlib import Path


def main(core_path, peer_path):
    core = json.loads(Path(core_path).read_text())
    peer = json.loads(Path(peer_path).read_text())
    ours_guided = core["policy_step"]["guided"]["median_ms"]
    ours_unguided = core["policy_step"]["unguided"]["median_ms"]
    peer_chunk = peer["inference_batch1"]["ddim10"]["median_ms"]
    cmp = {"peer_unguided_chunk_ms": peer_chunk, "ours_guided_chunk_ms": ours_guided,
           "ours_unguided_chunk_ms": ours_unguided,
           "guided_over_peer_unguided": round(ours_guided / peer_chunk, 3),
           "target_guided_over_peer_unguided": 0.5,
           "peer_peak_rss_mb": peer["memory"]["peak_rss_mb"]}
    if "guided_bfloat16" in core["policy_step"]:
        ours_bf16 = core["policy_step"]["guided_bfloat16"]["median_ms"]
        cmp.update(ours_guided_bfloat16_chunk_ms=ours_bf16,
                   guided_bfloat16_over_peer_unguided=round(ours_bf16 / peer_chunk, 3))
    for bs in (64, 16):
        key = f"bs{bs}"
        if key not in peer["train_step"]:
            continue
        p = peer["train_step"][key]["median_ms"]
        for name in (f"dp_batch{bs}", f"sage_batch{bs}", f"dp_batch{bs}_peer_recipe"):
            if name in core["train"]:
                o = core["train"][name]["median_ms"]
                cmp[f"train_{name}_ms"] = o
                cmp[f"train_{name}_samples_per_s_over_peer"] = round(p / o, 3)
                cmp[f"train_{name}_peak_rss_mb"] = core["train"][name]["peak_rss_mb"]
        cmp[f"peer_train_bs{bs}_ms"] = p
    core["peer"] = {"versions": peer.get("versions"), "train_step": peer["train_step"],
                    "inference_batch1": peer["inference_batch1"], "memory": peer["memory"], "params": peer["params"]}
    core["comparison"] = cmp
    Path(core_path).write_text(json.dumps(core, indent=1) + "\n")
    print(json.dumps(cmp, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:3])
