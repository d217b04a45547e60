"""Open-loop action error of a checkpoint on recorded demonstrations: replay each episode's frames
through ``Policy.step`` (the stage recurrence on every frame, a chunk every n_action_steps) and compare
each chunk with the demonstrated actions, by index in the chunk. A diagnosis for a policy that fails in
closed loop: errors much larger than the demonstration's step size mean the denoiser is undertrained,
an error that is smallest at a time shift other than 0 means the action targets are misaligned.

    python launch/open_loop_error.py --checkpoint runs/pb_sage --dataset data/push_buttons --episodes 0,1,2 \
        [--sampler ddim --inference_steps 10] --out open_loop_error.json
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from absl import app, flags

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Checkpoint directory.", required=True)
flags.DEFINE_string("dataset", None, "Dataset directory (the demonstrations to replay).", required=True)
flags.DEFINE_list("episodes", ["0", "1", "2"], "Episode indices.")
flags.DEFINE_enum("sampler", None, ["ddim", "ddpm"], "Override the checkpoint's sampler.")
flags.DEFINE_integer("inference_steps", None, "Override the number of denoising steps.")
flags.DEFINE_float("guidance_scale", None, "Override w.")
flags.DEFINE_list("shifts", ["-2", "-1", "0", "1", "2"], "Time shifts of the demonstrated actions to compare with.")
flags.DEFINE_string("out", "open_loop_error.json", "Output JSON.")


def main(argv):
    del argv
    from sage_jax.data.dataset import Dataset
    from sage_jax.policy import Policy

    policy = Policy.load(FLAGS.checkpoint, inference_steps=FLAGS.inference_steps, guidance_scale=FLAGS.guidance_scale)
    if FLAGS.sampler:
        policy.sampling = dataclasses.replace(policy.sampling, sampler=FLAGS.sampler)
        policy._compile()
    ds = Dataset.open(FLAGS.dataset)
    n = int(policy.spec.n_action_steps)
    shifts = [int(s) for s in FLAGS.shifts]
    by_index, by_shift, stage_hits, frames, steps = np.zeros(n), {s: [] for s in shifts}, 0, 0, []
    chunks = 0
    for e in (int(x) for x in FLAGS.episodes):
        ep = ds.load_episode(e)
        labels = ds.read_labels(e)
        cam = next(iter(policy.spec.cameras))
        act = np.asarray(ep.action)
        steps.append(np.linalg.norm(np.diff(act[:, :3], axis=0), axis=1))
        policy.reset()
        for t in range(len(act)):
            want = t % n == 0
            out = policy.step({"rgb": {cam: np.asarray(ep.rgb[cam][t])}, "proprio": np.asarray(ep.proprio[t])},
                              sample_chunk=want)
            if labels is not None:
                stage_hits += int(np.argmax(out.stage_probs) == labels.stage[t])
                frames += 1
            if want and t + min(shifts) >= 0 and t + n + max(shifts) <= len(act):
                pos = out.action_chunk[:, :3]
                by_index += np.linalg.norm(pos - act[t:t + n, :3], axis=1)
                chunks += 1
                for s in shifts:
                    by_shift[s].append(float(np.linalg.norm(pos - act[t + s:t + s + n, :3], axis=1).mean()))
    step = np.concatenate(steps)
    result = {
        "checkpoint": FLAGS.checkpoint, "dataset": FLAGS.dataset, "episodes": FLAGS.episodes, "chunks": chunks,
        "sampler": policy.sampling.sampler, "inference_steps": policy.sampling.inference_steps,
        "guidance_scale": policy.sampling.guidance_scale,
        "position_error_mm_by_chunk_index": np.round(1e3 * by_index / max(chunks, 1), 2).tolist(),
        "position_error_mm_by_time_shift": {str(s): round(1e3 * float(np.mean(v)), 2) for s, v in by_shift.items()},
        "demonstration_step_mm": {"median": round(1e3 * float(np.median(step)), 2), "max": round(1e3 * float(step.max()), 2)},
        "stage_accuracy": stage_hits / frames if frames else None,
    }
    print(json.dumps(result, indent=1))
    with open(FLAGS.out, "w") as f:
        json.dump(result, f, indent=1)


if __name__ == "__main__":
    app.run(main)
