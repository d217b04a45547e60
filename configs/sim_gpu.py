"""SAGE on a simulated task, GPU-sized (Diffusion Policy's image architecture: ResNet18-GroupNorm,
spatial softmax, UNet 256/512/1024) on 96 x 96 images with 84 x 84 crops.

    python -m sage_jax.collect --task push_buttons --episodes 150 --image_size 96 --out data/push_buttons_96
    python -m sage_jax.train --config configs/sim_gpu.py --workdir runs/push_buttons_gpu \
        --config.dataset=data/push_buttons_96

`get_config("tiny")` shrinks it for a smoke test.
"""

from sage_jax.config_base import default_config, parse_arg


def get_config(arg=None):
    args = parse_arg(arg, tiny=False)
    c = default_config()  # the defaults are the GPU-sized model
    c.data.window = 8
    c.data.crop = 84
    c.train.batch_size = 64
    c.train.steps = 60000
    c.train.checkpoint_every = 5000
    c.train.log_every = 200
    if args.tiny:
        c.data.crop = 28
        c.model.vision.widths = (8, 16)
        c.model.vision.blocks = (1, 1)
        c.model.unet.down_dims = (16, 32, 64)
        c.train.batch_size = 8
        c.train.steps = 10
        c.train.checkpoint_every = 10
        c.train.tensorboard = False
    return c
