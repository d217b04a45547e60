"""The action-chunk latency of configs/dp_reference.py against the peer's, in rounds taken in turn.

    python launch/bench_chunk.py --rounds 3 --out bench_chunk.json

Each round runs the peer (shared/bench/peer_lerobot_dp.py: its unguided 10-step DDIM chunk at batch 1,
after one short training step it always takes) and then sage_jax's guided chunk with each inference
weight precision (`launch/bench_core.py --part infer`). This machine's speed drifts from minute to
minute, so each round's ratios are computed within the round; the summary gives their median and range.
The issue's target is guided (both branches) at most 0.5x the peer's unguided chunk.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sage_jax.models.precision import WEIGHTS_DTYPES  # noqa: E402  (no jax import at module level)

PEER_SCRIPT = ROOT.parent / "shared" / "bench" / "peer_lerobot_dp.py"
PEER_PYTHONS = (ROOT / "peer_venv/bin/python", ROOT.parent / "peer_venv/bin/python", Path("/work/peer_venv/bin/python"))


def peer_chunk_ms(python: str, iters: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "peer.json"
        subprocess.run([python, str(PEER_SCRIPT), "--batch-sizes", "16", "--train-iters", "1", "--train-warmup", "0",
                        "--infer-iters", str(iters), "--infer-warmup", "3", "--skip-select-action", "--out", str(out)],
                       check=True, capture_output=True, text=True)
        return json.loads(out.read_text())["inference_batch1"]["ddim10"]["median_ms"]


def ours_chunk(guided: bool, weights_dtype: str, iters: int) -> dict:
    out = subprocess.run([sys.executable, str(ROOT / "launch" / "bench_core.py"), "--part", "infer",
                          "--guided", str(int(guided)), "--weights_dtype", weights_dtype,
                          "--infer_iters", str(iters)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--peer_python", default=None, help="the peer's venv python (default: the first of peer_venv/...)")
    ap.add_argument("--out", default="bench_chunk.json")
    args = ap.parse_args()
    python = args.peer_python or next((str(p) for p in PEER_PYTHONS if p.exists()), None)
    if python is None or not PEER_SCRIPT.exists():
        sys.exit(f"bench_chunk: needs the peer's venv (--peer_python; see the header of {PEER_SCRIPT})")
    rows = [("guided", True, "float32"), ("unguided", False, "float32")]
    rows += [(f"guided_{w}", True, w) for w in WEIGHTS_DTYPES if w != "float32"]
    rounds = []
    for r in range(args.rounds):
        peer = peer_chunk_ms(python, args.iters)
        ours = {name: ours_chunk(guided, w, args.iters) for name, guided, w in rows}
        ratios = {name: round(v["median_ms"] / peer, 3) for name, v in ours.items()}
        rounds.append({"peer_unguided_ms": peer, "ours": ours, "over_peer_unguided": ratios})
        print(f"round {r + 1}/{args.rounds}: peer unguided {peer:.1f} ms; "
              + ", ".join(f"{n} {v['median_ms']:.1f} ms ({ratios[n]:.2f}x)" for n, v in ours.items()), file=sys.stderr)
    summary = {name: {"median": statistics.median(rd["over_peer_unguided"][name] for rd in rounds),
                      "min": min(rd["over_peer_unguided"][name] for rd in rounds),
                      "max": max(rd["over_peer_unguided"][name] for rd in rounds)} for name, _, _ in rows}
    result = {"config": "configs/dp_reference.py", "ddim_steps": 10, "batch": 1, "target_guided_over_peer_unguided": 0.5,
              "rounds": rounds, "over_peer_unguided": summary}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
