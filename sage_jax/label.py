"""Semi-automatic stage labeling (DESIGN §4): a person labels a few episodes, a model the rest.

    python -m sage_jax.label fork   --dataset data/sort_blocks --out data/ws   # workspace; labels -> ground_truth/
    python -m sage_jax.label select --dataset data/ws --budget 20          # core-set: episodes to label
        # (trains the diffusion-only encoder in <dataset>/labeling/encoder first; --encoder_workdir,
        #  --encoder_config=configs/autolabel.py:encoder,small to choose; --method=random for the baseline)
    python -m sage_jax.label serve  --dataset data/ws                          # labeling page on 127.0.0.1:8765
    python -m sage_jax.label import --dataset data/ws --boundaries marks.csv   # or boundaries from a file
    python -m sage_jax.label train  --dataset data/ws --workdir runs/autolabel [--config configs/autolabel.py]
    python -m sage_jax.label apply  --dataset data/ws --workdir runs/autolabel [--smoothing viterbi]
    python -m sage_jax.label report --dataset data/ws                          # accuracy vs ground_truth/

Every verb reads and writes files only; errors print one line and exit with status 2.
"""

from __future__ import annotations

import json
import sys

from absl import app, flags
from ml_collections import config_flags

VERBS = ("fork", "select", "serve", "import", "train", "apply", "report")

_DATASET = flags.DEFINE_string("dataset", None, "dataset directory (a workspace made by `fork` for experiments)")
_OUT = flags.DEFINE_string("out", None, "fork: the new workspace; report: output directory "
                           "(default <dataset>/labeling/report)")
_BUDGET = flags.DEFINE_integer("budget", None, "select: number of episodes to label")
_METHOD = flags.DEFINE_enum("method", "active", ["active", "random"], "select: core-set or uniform random")
_SEED = flags.DEFINE_integer("seed", 0, "select: seed (tie-breaks, random selection)")
_FRAME_STRIDE = flags.DEFINE_integer("frame_stride", 1, "select: use every n-th frame in the coverage (1 = all)")
_ENCODER_WORKDIR = flags.DEFINE_string("encoder_workdir", None, "select: workdir of the diffusion-only encoder "
                                       "(default <dataset>/labeling/encoder; trained there first if it has no "
                                       "checkpoint)")
_ENCODER_CONFIG = config_flags.DEFINE_config_file("encoder_config", None, "select: config of the encoder "
                                                  "(default configs/autolabel.py:encoder)", lock_config=False)
_CONFIG = config_flags.DEFINE_config_file("config", None, "train: config (default configs/autolabel.py)",
                                          lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "train/apply: workdir of the auto-label model")
_LABEL_SOURCES = flags.DEFINE_string("label_sources", "manual", "train: label sources to learn from")
_BOUNDARIES = flags.DEFINE_string("boundaries", None, "import: CSV (episode,frame,stage) or JSON boundary file")
_SMOOTHING = flags.DEFINE_enum("smoothing", "none", ["none", "forward_backward", "viterbi", "io_forward_backward",
                                                     "io_viterbi"],
                               "apply: offline smoothing over the whole episode (io_: the network's own "
                               "transitions as an input-output HMM)")
_PRIOR = flags.DEFINE_enum("stage_prior", "left_to_right", ["left_to_right", "cycle"],
                           "apply: smoothing prior (stages only advance, or follow the task's cycle)")
_SWITCH = flags.DEFINE_float("switch_prob", 0.05, "apply: smoothing prior's per-frame stage-advance probability")
_GROUND_TRUTH = flags.DEFINE_string("ground_truth", None, "report: directory of ground-truth npz labels or a "
                                    "dataset (default <dataset>/ground_truth)")
_TIMELINES = flags.DEFINE_bool("timelines", True, "report: write a PNG timeline per episode")
_HOST = flags.DEFINE_string("host", "127.0.0.1", "serve: address to bind (127.0.0.1 = this machine only)")
_PORT = flags.DEFINE_integer("port", 8765, "serve: port (0 = any free port)")


def _need(flag, verb):
    if flag.value is None:
        raise app.UsageError(f"{verb}: flag --{flag.name} is required")
    return flag.value


def _default_config(arg=None):
    """configs/autolabel.py of this checkout (flags may name another file)."""
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "configs" / "autolabel.py"
    if not path.exists():
        raise app.UsageError(f"no default config at {path}: pass --config / --encoder_config")
    spec = importlib.util.spec_from_file_location("labeling_autolabel_config", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.get_config(arg)


def _open(verb):
    from sage_jax.data.dataset import Dataset
    return Dataset.open(_need(_DATASET, verb))


def run(verb: str) -> dict | None:
    if verb == "fork":
        from sage_jax.labeling.workspace import fork
        ds = fork(_need(_DATASET, verb), _need(_OUT, verb))
        return {"workspace": str(ds.root), "episodes": len(ds)}
    if verb == "select":
        from sage_jax.labeling.selection import select
        ds = _open(verb)
        budget = _need(_BUDGET, verb)
        encoder = None
        if _METHOD.value == "active":
            from sage_jax.labeling import autolabel
            from sage_jax.labeling.model_io import load_model
            from sage_jax.labeling.coreset import SelectionError
            from sage_jax.labeling.workspace import manual_episodes
            workdir = _ENCODER_WORKDIR.value or str(ds.root / "labeling" / "encoder")
            free = len(ds) - len(manual_episodes(ds))
            if not 1 <= budget <= free:  # fail before training anything
                raise SelectionError(f"--budget={budget}: expected 1..{free} ({len(ds)} episodes in {ds.root}, "
                                     f"{len(ds) - free} already labeled by hand)")
            # An existing encoder is used as is, unless --encoder_config asks to (resume) training it.
            if _ENCODER_CONFIG.value is not None or not autolabel.has_checkpoint(workdir):
                print(f"core-set encoder (diffusion loss only) in {workdir}", flush=True)
                autolabel.train_encoder(ds.root, workdir, _ENCODER_CONFIG.value or _default_config("encoder"))
            encoder = load_model(workdir)
        info = select(ds, budget, method=_METHOD.value, encoder=encoder, seed=_SEED.value,
                      frame_stride=_FRAME_STRIDE.value)
        print("episodes to label:", " ".join(info["episodes"]))
        return info
    if verb == "serve":
        from sage_jax.labeling.server import LabelingServer
        server = LabelingServer(_open(verb), _HOST.value, _PORT.value)
        print(f"labeling page: {server.url}  (Ctrl-C to stop)", flush=True)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        return None
    if verb == "import":
        from sage_jax.labeling.boundaries import import_boundaries
        ds = _open(verb)
        written = import_boundaries(ds, _need(_BOUNDARIES, verb))
        return {"imported": [ds.episode_ids[i] for i in written]}
    if verb == "train":
        from sage_jax.labeling.autolabel import train_autolabel
        ds = _open(verb)
        config = _CONFIG.value if _CONFIG.value is not None else _default_config()
        return train_autolabel(ds.root, _need(_WORKDIR, verb), config, _LABEL_SOURCES.value)
    if verb == "apply":
        from sage_jax.labeling.apply import apply_labels
        from sage_jax.labeling.model_io import load_model
        ds = _open(verb)
        res = apply_labels(load_model(_need(_WORKDIR, verb)), ds, smoothing_method=_SMOOTHING.value,
                           stage_prior=_PRIOR.value, switch_prob=_SWITCH.value)
        return res.to_json()
    if verb == "report":
        from sage_jax.labeling.report import report
        out = report(_open(verb), _OUT.value, _GROUND_TRUTH.value, timelines=_TIMELINES.value)
        return {k: v for k, v in out.items() if k != "per_episode"}
    raise app.UsageError(f"unknown verb {verb!r}; expected one of {', '.join(VERBS)}")


def main(argv):
    if len(argv) != 2 or argv[1] not in VERBS:
        raise app.UsageError(f"usage: python -m sage_jax.label {{{'|'.join(VERBS)}}} --dataset DIR [flags]")
    from sage_jax.data.dataset import DatasetError
    try:
        result = run(argv[1])
    except (DatasetError, ValueError, FileNotFoundError) as e:  # BoundaryError, SelectionError, LabelingError too
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    if result is not None:
        print(json.dumps(result, default=str))


if __name__ == "__main__":
    app.run(main)
