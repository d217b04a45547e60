"""The reference architecture for benchmarks (launch/bench_core.sh): ResNet18-GroupNorm on 84 x 84 crops of
96 x 96 images, spatial softmax with 32 keypoints, UNet down dims 256/512/1024, kernel 5, step embedding 128,
horizon 16, 2 observation steps, action and state dimension 7 (used as stored: data.rotation='none').

    bash launch/bench_core.sh            # writes bench_core.json
    python -m sage_jax.train --config configs/dp_reference.py --workdir runs/ref --config.dataset=DIR

`get_config("tiny")` keeps the wiring but shrinks every size (for a test of the benchmark script).
"""

from sage_jax.config_base import default_config, parse_arg


def get_config(arg=None):
    args = parse_arg(arg, tiny=False)
    c = default_config()
    c.data.rotation = "none"
    c.data.crop = 84
    c.data.window = 1
    c.model.vision.widths = (64, 128, 256, 512)
    c.model.vision.blocks = (2, 2, 2, 2)
    c.model.vision.stem_kernel = 7
    c.model.vision.stem_stride = 2
    c.model.vision.stem_pool = True
    c.model.vision.num_keypoints = 32
    c.model.vision.feature_dim = 64
    c.model.unet.down_dims = (256, 512, 1024)
    c.model.unet.kernel_size = 5
    c.model.unet.step_embed_dim = 128
    c.model.horizon = 16
    c.model.n_obs_steps = 2
    c.model.n_action_steps = 8
    c.train.batch_size = 64
    c.diffusion.inference_steps = 10
    if args.tiny:
        c.data.crop = 28
        c.model.vision.widths = (8, 16)
        c.model.vision.blocks = (1, 1)
        c.model.unet.down_dims = (16, 32, 64)
        c.model.unet.step_embed_dim = 16
        c.train.batch_size = 4
    return c
