"""SAGE on a simulated task, sized for a 2-core CPU (a run fits in well under 45 minutes).

    python -m sage_jax.collect --task push_buttons --episodes 150 --image_size 64 --out data/push_buttons
    python -m sage_jax.train --config configs/sim_cpu.py --workdir runs/push_buttons_sage \
        --config.dataset=data/push_buttons
    # the Diffusion Policy baseline is the same run with the stage branch off:
    python -m sage_jax.train --config configs/sim_cpu.py --workdir runs/push_buttons_dp \
        --config.dataset=data/push_buttons --config.model.use_state=False

`get_config("quick")` is the README quick start's few-minute variant; `get_config("tiny")` is for tests.
The GPU-sized twin is configs/sim_gpu.py.
"""

from sage_jax.config_base import default_config, parse_arg


def get_config(arg=None):
    args = parse_arg(arg, quick=False, tiny=False)
    c = default_config()
    c.data.window = 4
    # No random crop: with a wrist camera only and absolute TCP targets, a crop's unknown offset is a
    # position error. At the survey height (0.28 m) a pixel of a 64 px image spans ~7 mm, so the usual
    # ±4 px crop of 56 from 64 would blur where the next button is by up to ±28 mm, more than the
    # button's 24 mm radius (push_buttons misses of 25-80 mm were measured with it).
    c.data.crop = 0
    c.model.vision.widths = (16, 32, 64, 128)
    c.model.vision.blocks = (1, 1, 1, 1)
    c.model.vision.stem_kernel = 3
    c.model.vision.stem_stride = 2
    c.model.vision.stem_pool = False
    c.model.vision.num_keypoints = 32
    c.model.vision.feature_dim = 64
    c.model.unet.down_dims = (64, 128, 256)
    c.model.unet.step_embed_dim = 64
    # x0 ("sample") prediction: within this CPU budget an ε-predicting denoiser stays far from the
    # demonstrations (open-loop replay on 12 demonstrations of one scene: 52-64 mm per action after 2000
    # steps, against 11-19 mm for x0 prediction after 4000; launch/open_loop_error.py). On random scenes
    # neither has solved push_buttons at this size yet (RESULTS.md). configs/sim_gpu.py keeps Diffusion
    # Policy's ε. Sampling and the guidance run in ε either way (diffusion.epsilon_from_output).
    c.diffusion.prediction_type = "sample"
    # The encoder learns from the 2 frames of each sample's last e_t; the window's 3 earlier frames are
    # encoded as constants of the backward pass (sage_jax.training.step.encode_window). The encoder's
    # backward pass over all 5 frames was most of a SAGE step here: 6000 steps took 46-53 minutes alone
    # on the 2 cores, over the 45-minute budget of a run (launch/bench_sim_train.py, RESULTS.md).
    c.train.vision_grad_frames = 2
    c.train.batch_size = 32
    c.train.steps = 6000
    c.train.lr = 3e-4
    c.train.warmup_steps = 300
    c.train.log_every = 100
    c.train.checkpoint_every = 500
    if args.quick:
        c.train.steps = 1500
        c.train.checkpoint_every = 500
        c.train.eval_episodes = 4
    if args.tiny:
        c.data.crop = 28
        c.model.vision.widths = (8, 16)
        c.model.vision.blocks = (1, 1)
        c.model.vision.num_keypoints = 8
        c.model.vision.feature_dim = 16
        c.model.state.hidden_dim = 32
        c.model.unet.down_dims = (16, 32, 64)
        c.model.unet.step_embed_dim = 16
        c.train.batch_size = 8
        c.train.steps = 20
        c.train.warmup_steps = 5
        c.train.log_every = 10
        c.train.checkpoint_every = 10
        c.train.tensorboard = False
        c.train.eval_episodes = 1
    return c
