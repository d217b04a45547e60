"""Add the peer's numbers and the ratios to bench_core.json (run by launch/bench_core.sh).

    python launch/compare_peer.py bench_core.json bench_peer.json [bench_peer_autocast.json]

The float32 rows are compared with the peer as it is; the bfloat16 rows (model.matmul_dtype="bfloat16")
with the peer's float32 numbers and, given its autocast run (launch/peer_autocast.py), with those.
"""

import json
import sys
from pathlib import Path


def main(core_path, peer_path, peer_autocast_path=None):
    core = json.loads(Path(core_path).read_text())
    peer = json.loads(Path(peer_path).read_text())
    amp = json.loads(Path(peer_autocast_path).read_text()) if peer_autocast_path else None
    ours_guided = core["policy_step"]["guided"]["median_ms"]
    ours_unguided = core["policy_step"]["unguided"]["median_ms"]
    peer_chunk = peer["inference_batch1"]["ddim10"]["median_ms"]
    cmp = {"peer_unguided_chunk_ms": peer_chunk, "ours_guided_chunk_ms": ours_guided,
           "ours_unguided_chunk_ms": ours_unguided,
           "guided_over_peer_unguided": round(ours_guided / peer_chunk, 3),
           "target_guided_over_peer_unguided": 0.5,
           "peer_peak_rss_mb": peer["memory"]["peak_rss_mb"]}
    for weights_dtype in ("bfloat16", "int8"):
        if f"guided_{weights_dtype}" in core["policy_step"]:
            ours = core["policy_step"][f"guided_{weights_dtype}"]["median_ms"]
            cmp[f"ours_guided_{weights_dtype}_chunk_ms"] = ours
            cmp[f"guided_{weights_dtype}_over_peer_unguided"] = round(ours / peer_chunk, 3)
    for bs in (64, 16):
        key = f"bs{bs}"
        if key not in peer["train_step"]:
            continue
        p = peer["train_step"][key]["median_ms"]
        for name in (f"dp_batch{bs}", f"sage_batch{bs}", f"dp_batch{bs}_peer_recipe", f"sage_batch{bs}_bfloat16",
                     f"dp_batch{bs}_bfloat16", f"sage_batch{bs}_remat", f"sage_batch{bs}_bfloat16_remat"):
            if name in core["train"]:
                o = core["train"][name]["median_ms"]
                cmp[f"train_{name}_ms"] = o
                cmp[f"train_{name}_samples_per_s_over_peer"] = round(p / o, 3)
                cmp[f"train_{name}_peak_rss_mb"] = core["train"][name]["peak_rss_mb"]
                if amp and "_bfloat16" in name and key in amp["train_step"]:
                    cmp[f"train_{name}_samples_per_s_over_peer_autocast"] = round(
                        amp["train_step"][key]["median_ms"] / o, 3)
        cmp[f"peer_train_bs{bs}_ms"] = p
        if amp and key in amp["train_step"]:
            cmp[f"peer_autocast_train_bs{bs}_ms"] = amp["train_step"][key]["median_ms"]
    core["peer"] = {"versions": peer.get("versions"), "train_step": peer["train_step"],
                    "inference_batch1": peer["inference_batch1"], "memory": peer["memory"], "params": peer["params"]}
    if amp:
        core["peer_autocast"] = {"train_step": amp["train_step"], "memory": amp["memory"]}
        cmp["peer_autocast_peak_rss_mb"] = amp["memory"]["peak_rss_mb"]
    core["comparison"] = cmp
    Path(core_path).write_text(json.dumps(core, indent=1) + "\n")
    print(json.dumps(cmp, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:4])
