"""SAGE: the state transition network and the state-aware diffusion policy as one
parameter container, and the pure functions that use it.

`SAGE` (a Linen module) only holds parameters and names the pieces; the program is
the functions below (`encode_observations`, `transition`, `epsilon`, `sample_actions`),
each a pure function of ``(model, params, ...)`` so they compose under ``jit``/``scan``.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Sequence

import jax
import jax.numpy as jnp
import flax.linen as nn

from sage_jax.models import diffusion
from sage_jax.models.state_transition import StateTransition
from sage_jax.models.unet import ConditionalUnet1D, films_per_step
from sage_jax.models.vision import ResNetEncoder, encoder_apply


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """Static architecture (hashable; built from ``config.model`` and the data spec)."""

    cameras: tuple[str, ...]
    proprio_dim: int  # model-space dimension (after the 6-D rotation transform)
    action_dim: int  # model-space dimension
    num_stages: int
    n_obs_steps: int = 2
    horizon: int = 16
    use_state: bool = True
    use_diffusion: bool = True  # False: the state transition network alone (the auto-label model)
    # vision
    vision_widths: tuple[int, ...] = (64, 128, 256, 512)
    vision_blocks: tuple[int, ...] = (2, 2, 2, 2)
    stem_kernel: int = 7
    stem_stride: int = 2
    stem_pool: bool = True
    num_keypoints: int = 32
    vision_feature_dim: int = 64
    # > 0: the encoder's Dense layer also reads its last feature map, 1x1-convolved to this many channels
    # (ResNetEncoder.grid_channels); 0: keypoints only (Diffusion Policy's encoder)
    vision_grid_channels: int = 0
    share_vision: bool = False
    # keep only the convolutions' outputs of the vision encoder for the backward pass (encode_frames)
    vision_remat: bool = False
    # state transition
    state_hidden_dim: int = 128
    lambda1: float = 0.8
    # UNet
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    # precision of the convolutions' matmuls (sage_jax.models.matmul): "float32" or "bfloat16"
    matmul_dtype: str = "float32"

    @property
    def frame_feature_dim(self) -> int:
        return len(self.cameras) * self.vision_feature_dim + self.proprio_dim

    @property
    def obs_feature_dim(self) -> int:
        """Dimension of e_t (features of n_obs_steps frames, concatenated)."""
        return self.n_obs_steps * self.frame_feature_dim


def vision_encoder(s: ModelSpec, name: str | None = None) -> ResNetEncoder:
    return ResNetEncoder(s.vision_widths, s.vision_blocks, s.stem_kernel, s.stem_stride, s.stem_pool,
                         s.num_keypoints, s.vision_feature_dim, s.vision_grid_channels, s.matmul_dtype, name=name)


def vision_param_key(s: ModelSpec, camera: str) -> str:
    """Where a camera's encoder parameters are in the SAGE parameter tree."""
    return "vision" if s.share_vision else f"vision_{camera}"


class SAGE(nn.Module):
    spec: ModelSpec

    def setup(self):
        s = self.spec
        if s.share_vision:
            shared = vision_encoder(s, name=vision_param_key(s, s.cameras[0]))
            self.vision = {c: shared for c in s.cameras}
        else:
            self.vision = {c: vision_encoder(s, name=vision_param_key(s, c)) for c in s.cameras}
        if s.use_state:
            self.state_transition = StateTransition(s.num_stages, s.obs_feature_dim, s.state_hidden_dim, s.lambda1)
        if s.use_diffusion:
            self.noise_predictor = ConditionalUnet1D(s.action_dim, s.down_dims, s.kernel_size, s.n_groups,
                                                     s.step_embed_dim, s.matmul_dtype)

    def encode_frame(self, images: Mapping[str, jax.Array], proprio):
        """Per-frame feature: vision keypoint features of each camera + proprioception. [N, F_frame]."""
        feats = [self.vision[c](images[c]) for c in self.spec.cameras]
        return jnp.concatenate(feats + [proprio], axis=-1)

    def transition(self, prev_stage_probs, e):
        return self.state_transition(prev_stage_probs, e)

    def epsilon(self, x, timesteps, cond, films=None):
        return self.noise_predictor(x, timesteps, cond, films)

    def __call__(self, images, proprio, prev_stage_probs, x, timesteps):
        """Touches every parameter (for init). images {cam: [N, H, W, 3]}, N = B * n_obs_steps."""
        b = prev_stage_probs.shape[0]
        f = self.encode_frame(images, proprio).reshape(b, -1)
        cond = f
        if self.spec.use_state:
            cond, logits = self.transition(prev_stage_probs, f)
            if not self.spec.use_diffusion:
                return logits
        return self.epsilon(x, timesteps, cond)


def init_params(model: SAGE, rng, image_shapes: Mapping[str, Sequence[int]]):
    """Initialise parameters for images of shape (H, W, 3) per camera (the crop size)."""
    s = model.spec
    n = s.n_obs_steps
    images = {c: jnp.zeros((n,) + tuple(image_shapes[c]), jnp.float32) for c in s.cameras}
    proprio = jnp.zeros((n, s.proprio_dim), jnp.float32)
    prev = jnp.zeros((1, s.num_stages), jnp.float32)
    x = jnp.zeros((1, s.horizon, s.action_dim), jnp.float32)
    return model.init(rng, images, proprio, prev, x, jnp.zeros((1,), jnp.int32))["params"]


def encode_frames(model: SAGE, params, images: Mapping[str, jax.Array], proprio):
    """Vision encoder batched over all frames: images {cam: [B, F, H, W, 3]}, proprio [B, F, P] -> [B, F, F_frame]."""
    b, f = proprio.shape[:2]
    flat_images = {c: v.reshape((b * f,) + v.shape[2:]) for c, v in images.items()}
    proprio = proprio.reshape(b * f, -1)
    if model.spec.vision_remat:
        feats = [encoder_apply(vision_encoder(model.spec), params[vision_param_key(model.spec, c)], flat_images[c],
                               remat=True) for c in model.spec.cameras]
        out = jnp.concatenate(feats + [proprio], axis=-1)
    else:
        out = model.apply({"params": params}, flat_images, proprio, method=SAGE.encode_frame)
    return out.reshape(b, f, -1)


def stack_observation_steps(frame_features, n_obs_steps: int):
    """[B, L + n_obs - 1, F] -> e [B, L, n_obs * F]: e_t concatenates frames t-n_obs+1 .. t."""
    length = frame_features.shape[1] - n_obs_steps + 1
    return jnp.concatenate([frame_features[:, k:k + length] for k in range(n_obs_steps)], axis=-1)


def transition_fn(model: SAGE, params):
    """The state transition as a pure (ŝ_prev, e) -> (m, logits) function for lax.scan."""
    def fn(prev, e):
        return model.apply({"params": params}, prev, e, method=SAGE.transition)
    return fn


def epsilon(model: SAGE, params, x, timesteps, cond, films=None):
    """The denoiser's raw output: ε, or x̂0 under diffusion.prediction_type="sample" (see diffusion.epsilon_from_output).

    films: the UNet's FiLM vectors for (timesteps, cond), precomputed (`unet.block_films`); then
    timesteps and cond are unused.
    """
    return model.apply({"params": params}, x, timesteps, cond, films, method=SAGE.epsilon)


# The sampler computes the UNet's FiLM vectors for all denoising steps before the loop when they take at
# most this many bytes (a guided dp_reference chunk at batch 1 with 10 DDIM steps: 1.1 MB; 64 guided rows
# over 100 DDPM steps would need 0.7 GB, and at such batch sizes the FiLM weights' reads are shared by
# many rows anyway).
FILM_PRECOMPUTE_MAX_BYTES = 32 << 20


def sample_actions(model: SAGE, params, schedule: diffusion.Schedule, cond_state, cond_agnostic, rng, *,
                   guidance_scale: float, num_inference_steps: int, sampler: str = "ddim", clip: bool = True,
                   prediction_type: str = "epsilon", guidance_min_noise: float = 0.0):
    """Sample normalised action chunks [B, horizon, A] conditioned on m_t (and e_t for guidance).

    With ``cond_agnostic`` given and ``guidance_scale`` != 0 both branches run in one batched UNet call
    per denoising step and are combined by `diffusion.guided_epsilon`; with ``guidance_min_noise`` > 0
    only the steps at timesteps >= that share of the training timesteps are guided (`diffusion.guidance_at`).
    """
    return sample_actions_ensemble(
        model, (params,), schedule, (cond_state,), None if cond_agnostic is None else (cond_agnostic,), rng,
        guidance_scale=guidance_scale, num_inference_steps=num_inference_steps, sampler=sampler, clip=clip,
        prediction_type=prediction_type, guidance_min_noise=guidance_min_noise)


def sample_actions_ensemble(model: SAGE, member_params: Sequence, schedule: diffusion.Schedule,
                            member_cond_state: Sequence, member_cond_agnostic: Sequence | None, rng, *,
                            guidance_scale: float, num_inference_steps: int, sampler: str = "ddim",
                            clip: bool = True, prediction_type: str = "epsilon", guidance_min_noise: float = 0.0):
    """`sample_actions` for K models of one architecture (a seed ensemble): one chain from one x_T, each
    denoising step with `diffusion.ensemble_epsilon` of the members' guided ε, each member conditioned on
    its own m_t (and e_t). With one member this is `sample_actions` exactly.
    """
    s = model.spec
    k = len(member_params)
    if k < 1 or len(member_cond_state) != k or (member_cond_agnostic is not None and len(member_cond_agnostic) != k):
        raise ValueError(f"sample_actions_ensemble: {k} members' params, {len(member_cond_state)} m_t and "
                         f"{'no' if member_cond_agnostic is None else len(member_cond_agnostic)} e_t; expected one each")
    b = member_cond_state[0].shape[0]
    rng_init, rng_chain = jax.random.split(rng)
    x_init = jax.random.normal(rng_init, (b, s.horizon, s.action_dim), jnp.float32)
    guided = member_cond_agnostic is not None and guidance_scale != 0.0
    min_t = diffusion.guidance_min_timestep(schedule, guidance_min_noise)
    conds = tuple(jnp.concatenate([cs, ca], 0) if guided else cs
                  for cs, ca in zip(member_cond_state, member_cond_agnostic or member_cond_state))

    def prepare_films(ts):
        """The FiLM vectors of every step and member, when they are small enough (None: the UNet computes them)."""
        def make(ps, cs):
            return tuple(films_per_step(p["noise_predictor"], ts, c, s.step_embed_dim) for p, c in zip(ps, cs))
        shapes = jax.eval_shape(make, tuple(member_params), conds)
        size = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes))
        return make(tuple(member_params), conds) if size <= FILM_PRECOMPUTE_MAX_BYTES else None

    def member_eps(params, cond, x, t, films):
        xb = jnp.concatenate([x, x], 0) if guided else x
        out = epsilon(model, params, xb, jnp.full((xb.shape[0],), t, jnp.int32), cond, films)
        eps = diffusion.epsilon_from_output(schedule, prediction_type, xb, out, t)
        if guided:
            return diffusion.guided_epsilon(eps[:b], eps[b:], diffusion.guidance_at(t, guidance_scale, min_t))
        return eps

    def eps_fn(x, t, step_films=None):
        films = (None,) * k if step_films is None else step_films
        return diffusion.ensemble_epsilon([member_eps(p, c, x, t, f) for p, c, f in zip(member_params, conds, films)])

    if sampler == "ddim":
        return diffusion.sample_ddim(schedule, eps_fn, x_init, num_inference_steps, clip, prepare_films)
    if sampler == "ddpm":
        return diffusion.sample_ddpm(schedule, eps_fn, x_init, rng_chain, clip, prepare_films)
    raise ValueError(f"diffusion.sampler={sampler!r}: expected 'ddim' or 'ddpm'")
