"""Models of the labeling pipeline (DESIGN §4): the auto-label model, or with ``:encoder``
the core-set feature encoder; ``:tiny`` shrinks either for tests (28 px crops of small
synthetic images), ``:small`` for a CPU on real 96 px data; ``:delta=S`` sets δ, ``:steps=N`` the steps,
``:crop=N`` the crop (56 for the simulator's 64 px images; the default 84 needs >= 84 px).

    python -m sage_jax.label train --config configs/autolabel.py --dataset data/ws --workdir runs/autolabel
    python -m sage_jax.label select --dataset data/ws --budget 20 --encoder_workdir runs/coreset_encoder \
        --encoder_config configs/autolabel.py:encoder

* auto-label model: the state transition network alone (``model.use_diffusion=False``) trained on the
  manually labeled episodes with soft labels, δ = ``data.soft_label_delta_s`` (1 s ≈ the paper's best
  60 frames at 60 fps; 0 = hard labels), and the KL loss; trained on free-running windows (scheduled
  sampling ramped to 1: after the ramp every frame but a window's first sees the model's own estimate).
* encoder: the Diffusion Policy baseline (``model.use_state=False``, diffusion loss only, no stage),
  trained on every episode; its frame features drive core-set selection.
The roles' fixed fields (use_state/use_diffusion, episodes, label_sources, val_fraction) are pinned by
`sage_jax.labeling.autolabel` whatever the config says.
"""

from sage_jax.config_base import default_config, parse_arg


def get_config(arg=None):
    a = parse_arg(arg, tiny=False, small=False, encoder=False, delta=1.0, steps=0, crop=0)
    c = default_config()
    c.data.val_fraction = 0.0
    c.train.eval_episodes = 0
    c.train.tensorboard = False
    if a.encoder:
        c.model.use_state = False
        c.train.steps = 3000
        c.train.batch_size = 64
    else:
        c.model.use_diffusion = False
        c.data.episodes = "labeled"
        c.data.label_sources = "manual"
        c.data.soft_label_delta_s = float(a.delta)
        # Free-running windows longer than a soft-label ramp (2δ + 1 frames): the network must learn to
        # finish a boundary from its own, possibly lagging, estimate. Teacher forcing or short, mostly
        # teacher-forced windows leave that untrained: a hesitant ramp falls back after the release and
        # the estimate stays one stage behind (the count of look-alike repeated stages is lost).
        c.data.window = 24
        c.train.state_input = "scheduled_sampling"
        c.train.scheduled_sampling_max = 1.0
        c.train.scheduled_sampling_ramp = 0.3
        c.train.steps = 3000
        c.train.batch_size = 32
        c.train.lr = 3e-4
        c.train.warmup_steps = 200
    c.train.checkpoint_every = 1000
    if a.tiny:
        c.data.window = 6 if not a.encoder else c.data.window
        c.data.crop = 28
        c.model.vision.widths = (16, 32)
        c.model.vision.blocks = (1, 1)
        c.model.vision.stem_kernel = 3
        c.model.vision.stem_stride = 1
        c.model.vision.stem_pool = False
        c.model.vision.num_keypoints = 16
        c.model.vision.feature_dim = 32
        c.model.state.hidden_dim = 64
        c.model.unet.down_dims = (32, 64, 128)
        c.model.unet.step_embed_dim = 32
        c.train.batch_size = 16
        c.train.steps = 60
        c.train.lr = 1e-3
        c.train.warmup_steps = 10
        c.train.log_every = 20
        c.train.checkpoint_every = 1000
        c.train.prefetch = 1
    if a.small:  # a CPU-sized encoder at the full crop (real 96 px datasets on a laptop; crop=56 for 64 px)
        c.model.vision.widths = (16, 32, 64)
        c.model.vision.blocks = (1, 1, 1)
        c.model.vision.num_keypoints = 16
        c.model.vision.feature_dim = 32
        c.model.state.hidden_dim = 64
        c.model.unet.down_dims = (64, 128, 256)
        c.train.batch_size = 16 if a.encoder else 12  # 12 windows of 24 frames for the auto-label model
        c.train.lr = 1e-3
        c.train.warmup_steps = 50
        c.train.steps = 1500 if not a.encoder else c.train.steps
    if a.steps:
        c.train.steps = int(a.steps)
    if a.crop:
        c.data.crop = int(a.crop)
    return c
