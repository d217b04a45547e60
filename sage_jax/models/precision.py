"""Inference weight precision: the noise predictor's convolution kernels in bfloat16.

A guided chunk at batch 1 is bound by reading the UNet's weights once per denoising step
(260 MB in float32 for configs/dp_reference.py). Storing its Conv1d / ConvTranspose1d kernels,
which hold ~94% of them, in bfloat16 halves that traffic; their matmuls then run in bfloat16 with
float32 accumulation (`sage_jax.models.layers._matmul`). Everything else (vision encoder, state
transition network, the UNet's Dense layers, biases, GroupNorm, activations) stays float32.
Training always keeps float32 weights; this is a load-time choice of the Policy.
(jax is imported inside `inference_weights`, so the runtime can validate its flags without it.)
"""

from __future__ import annotations

WEIGHTS_DTYPES = ("float32", "bfloat16")


def check_weights_dtype(weights_dtype: str, *, name: str = "weights_dtype") -> str:
    if weights_dtype not in WEIGHTS_DTYPES:
        raise ValueError(f"{name}={weights_dtype!r}: expected one of {', '.join(WEIGHTS_DTYPES)}")
    return weights_dtype


def inference_weights(params, weights_dtype: str = "float32"):
    """Params with the noise predictor's conv kernels (3-D ``kernel`` leaves) cast to ``weights_dtype``."""
    import jax
    import jax.numpy as jnp

    check_weights_dtype(weights_dtype)
    if weights_dtype == "float32" or "noise_predictor" not in params:
        return params
    dtype = jnp.dtype(weights_dtype)

    def cast(path, leaf):
        is_conv_kernel = getattr(path[-1], "key", None) == "kernel" and leaf.ndim == 3
        return leaf.astype(dtype) if is_conv_kernel else leaf

    return {**params, "noise_predictor": jax.tree_util.tree_map_with_path(cast, params["noise_predictor"])}
