"""The full set of config fields with their defaults; every file in configs/ starts here.

Paper values without published numbers are chosen here and documented:
  model.state.lambda1 = 0.8   FiLM mix λ1: mostly the modulated feature, a residual of e_t keeps gradients healthy.
  train.lambda2       = 1.0   weight of the diffusion loss against the state loss (both are O(1) at init).
  diffusion.p_drop    = 0.2   probability of conditioning on e_t instead of m_t in training (CFG dropout).
  diffusion.guidance_scale = 1.0  w in ε̃ = ε(m) + w (ε(m) − ε(e)).
  diffusion.guidance_min_noise = 0.0  guidance at every denoising step, as the paper (an extension: > 0 guides only
                                      the steps at timesteps >= that share of the chain, diffusion.guidance_at).
"""

from __future__ import annotations

import ml_collections


def default_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0
    c.dataset = ""  # path of a dataset directory (sage_jax.data.dataset)

    c.data = ml_collections.ConfigDict()
    c.data.window = 8  # L: frames per window of the scanned state recurrence
    c.data.rotation = "rot6d"  # 'rot6d' (network sees 6-D rotations) or 'none' (vectors used as stored)
    # 'absolute' targets (Diffusion Policy) or 'relative' to the TCP pose observed with the chunk (UMI);
    # sage_jax.data.action_frame. Evaluation and the robot always get absolute targets. On sort_blocks
    # (sim_cpu, 9000 steps) relative made 0.65 / 0.45 at the last stage against absolute's 1.00 / 0.85
    # (standard / distracting; RESULTS.md 2026-12-24, eighth sitting)
    c.data.action_frame = "absolute"
    c.data.crop = 84  # square crop in pixels (random in training, centre at evaluation); 0 = no crop
    c.data.val_fraction = 0.1  # held-out episodes (deterministic split)
    c.data.soft_label_delta_s = 0.0  # soft-label half-width δ in seconds (0 = hard labels)
    c.data.initial_stage = 0  # stage prior at the start of an episode
    c.data.max_episodes = 0  # use only the first N episodes (0 = all)
    c.data.label_sources = "manual,sim,auto"  # episodes whose labels come from these sources train the state
    c.data.episodes = "all"  # 'all', or 'labeled' (only fully labeled episodes of data.label_sources)

    c.model = ml_collections.ConfigDict()
    c.model.use_state = True  # False = the Diffusion Policy baseline (no stage branch)
    c.model.use_diffusion = True  # False = the state transition network alone (auto-label model)
    # the convolutions' matmul operands in training and inference: "float32", or "bfloat16" (float32
    # accumulation, weights and optimizer; sage_jax.models.matmul)
    c.model.matmul_dtype = "float32"
    c.model.n_obs_steps = 2
    c.model.horizon = 16
    c.model.n_action_steps = 8
    c.model.vision = ml_collections.ConfigDict()
    c.model.vision.widths = (64, 128, 256, 512)
    c.model.vision.blocks = (2, 2, 2, 2)
    c.model.vision.stem_kernel = 7
    c.model.vision.stem_stride = 2
    c.model.vision.stem_pool = True
    c.model.vision.num_keypoints = 32
    c.model.vision.feature_dim = 64
    # > 0: the encoder also reads its last feature map at every position, 1x1-convolved to this many
    # channels, beside the spatial-softmax keypoints (sage_jax.models.vision.ResNetEncoder); 0: keypoints only
    c.model.vision.grid_channels = 0
    c.model.vision.share_across_cameras = False
    # keep only the encoder's convolution outputs for the backward pass and recompute its GroupNorms,
    # ReLUs and max-pool (sage_jax.models.remat): the same gradients, about a third less training memory
    # at dp_reference's batch 64, a few per cent more time
    c.model.vision.remat = False
    c.model.state = ml_collections.ConfigDict()
    c.model.state.hidden_dim = 128
    c.model.state.lambda1 = 0.8
    c.model.unet = ml_collections.ConfigDict()
    c.model.unet.down_dims = (256, 512, 1024)
    c.model.unet.kernel_size = 5
    c.model.unet.n_groups = 8
    c.model.unet.step_embed_dim = 128

    c.diffusion = ml_collections.ConfigDict()
    c.diffusion.train_timesteps = 100
    c.diffusion.beta_schedule = "squaredcos_cap_v2"
    c.diffusion.clip_sample = True
    c.diffusion.sampler = "ddim"  # 'ddim' or 'ddpm'
    # What the denoiser predicts: 'epsilon' (Diffusion Policy's default) or 'sample' (the clean chunk x0;
    # far better chunks for a short training budget, see configs/sim_cpu.py). Sampling and CFG run in ε.
    c.diffusion.prediction_type = "epsilon"
    c.diffusion.inference_steps = 10
    c.diffusion.guidance_scale = 1.0
    c.diffusion.guidance_min_noise = 0.0
    c.diffusion.p_drop = 0.2

    c.train = ml_collections.ConfigDict()
    c.train.batch_size = 64
    c.train.steps = 20000
    c.train.lr = 1e-4
    c.train.warmup_steps = 500
    c.train.betas = (0.95, 0.999)
    c.train.weight_decay = 1e-6
    c.train.grad_clip = 10.0
    c.train.ema = True  # keep the EMA of the weights (DESIGN §5); False: act with the trained weights
    c.train.ema_power = 0.75
    c.train.ema_max = 0.9999
    c.train.lambda2 = 1.0
    c.train.state_input = "scheduled_sampling"  # or 'teacher_forcing'
    c.train.scheduled_sampling_max = 0.5  # final probability of feeding the model's own previous estimate
    c.train.scheduled_sampling_ramp = 0.3  # fraction of training over which it ramps up from 0
    c.train.diffusion_frames = 1  # last window frames that get the diffusion loss
    # the vision encoder learns from the last N frames of each window sample (the n_obs_steps frames of
    # the last e_t, say) and encodes the earlier ones as constants of the backward pass; 0 = every frame.
    # The losses are the same; a SAGE step on a CPU is mostly the encoder's backward (sage_jax.training.step)
    c.train.vision_grad_frames = 0
    # stale previous stage: with this probability a window's previous-stage input is the label of
    # 1..stage_prev_lag_frames frames further back (teaches catching up after a missed transition)
    c.train.stage_prev_lag_prob = 0.0
    c.train.stage_prev_lag_frames = 5
    # leave the actions of a simulated expert's missed attempts (the close, press or dip made off target,
    # and its rise: the dataset's action_weight = 0) out of the denoiser's loss; their frames still train
    # the state transition (sage_jax.data.sampler). On sort_blocks it was worse (last stage 0.70 against
    # 0.90, endless 18.3 against 33.0; RESULTS.md 2026-12-21), so it is off
    c.train.skip_missed_actions = False
    c.train.log_every = 50
    c.train.checkpoint_every = 1000
    c.train.keep_checkpoints = 3
    c.train.max_steps_this_run = 0  # stop (with a checkpoint) after this many steps; rerun to continue. 0 = off
    c.train.tensorboard = True
    c.train.prefetch = 2
    c.train.eval_episodes = 8  # held-out episodes scored (stage accuracy, action error) at the end

    c.robot = ml_collections.ConfigDict()  # safety limits the robot runtime reads from the checkpoint
    c.robot.workspace_low = (-0.9, -0.9, 0.0)
    c.robot.workspace_high = (0.9, 0.9, 0.9)
    c.robot.max_linear_speed = 0.25  # m/s
    c.robot.max_angular_speed = 1.0  # rad/s
    return c


def parse_arg(arg: str | None, **defaults) -> ml_collections.ConfigDict:
    """big_vision-style ``file.py:key=value,flag`` arguments, typed by the defaults."""
    out = ml_collections.ConfigDict(defaults)
    if not arg:
        return out
    for item in arg.split(","):
        if not item:
            continue
        if "=" not in item:
            key, value = item, "True"
        else:
            key, value = item.split("=", 1)
        if key not in defaults:
            raise ValueError(f"config argument {key!r} unknown; expected one of {sorted(defaults)}")
        kind = type(defaults[key])
        out[key] = (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)
    return out
