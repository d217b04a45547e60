"""A tiny SAGE for tests and smoke runs (seconds per hundred steps on a laptop CPU).

    python -m sage_jax.train --config configs/tiny.py --workdir /tmp/sage_tiny --config.dataset=/tmp/synthetic
"""

from sage_jax.config_base import default_config


def get_config(arg=None):
    c = default_config()
    c.data.window = 6
    c.data.crop = 28
    c.data.val_fraction = 0.2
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
    c.train.batch_size = 32
    c.train.diffusion_frames = 6  # every window frame trains the denoiser: 6x the chunks per step
    c.train.steps = 1200
    c.train.lr = 1e-3
    c.train.warmup_steps = 20
    c.train.log_every = 20
    c.train.checkpoint_every = 100
    c.train.tensorboard = False
    c.train.eval_episodes = 4
    return c
