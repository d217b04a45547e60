"""Inference weight precision: the noise predictor's convolution kernels in bfloat16.

A guided chunk at batch 1 is bound by reading the UNet's weights once per denoising step
(260 MB in float32 for configs/dp_reference.py). Storing its Conv1d / ConvTranspose1d kernels,
which hold ~94% of them, in bfloat16 halves that traffic; their matmuls then run in bfloat16 with
float32 accumulation. Everything else (vision encoder, state transition network, the UNet's Dense
layers, biases, GroupNorm, activations) stays float32.

The bfloat16 kernels are also stored in the layout their matmul reads fastest, output channels first:
a Conv1d's ``kernel`` [K, C_in, C_out] becomes ``kernel_t`` [C_out, K * C_in], a ConvTranspose1dX2's
``kernel`` [4, C_in, C_out] becomes its two taps' halves ``even_t`` and ``odd_t`` [C_out, 2 * C_in]
(`sage_jax.models.layers` uses whichever it finds). On this machine's CPU a [8, 5120] x [5120, 1024]
bfloat16 product whose weights come from memory takes 2.1 ms with the kernel as [K, N] and 0.96 ms
as [N, K] (the product's input is made 2-D first: with a 3-D input XLA turns the kernel back to [K, N]
with a copy); float32 is faster as [K, N], so float32 weights keep the training layout. A guided
10-step dp_reference chunk: 245 ms with bfloat16 kernels as [K, N], 139 ms as [N, K].
Training always keeps float32 weights; this is a load-time choice of the Policy.
(jax is imported inside `inference_weights`, so the runtime can validate its flags without it.)
"""

from __future__ import annotations

WEIGHTS_DTYPES = ("float32", "bfloat16")
MATMUL_DTYPES = ("float32", "bfloat16")  # training: model.matmul_dtype (sage_jax.models.matmul)


def check_matmul_dtype(matmul_dtype: str, *, name: str = "model.matmul_dtype") -> str:
    if matmul_dtype not in MATMUL_DTYPES:
        raise ValueError(f"{name}={matmul_dtype!r}: expected one of {', '.join(MATMUL_DTYPES)}")
    return matmul_dtype


def check_weights_dtype(weights_dtype: str, *, name: str = "weights_dtype") -> str:
    if weights_dtype not in WEIGHTS_DTYPES:
        raise ValueError(f"{name}={weights_dtype!r}: expected one of {', '.join(WEIGHTS_DTYPES)}")
    return weights_dtype


def inference_weights(params, weights_dtype: str = "float32"):
    """Params with the noise predictor's conv kernels in ``weights_dtype`` (bfloat16: in the inference
    layout above); float32 returns ``params`` as they are."""
    import jax.numpy as jnp

    from sage_jax.models.layers import conv_transpose_halves

    check_weights_dtype(weights_dtype)
    if weights_dtype == "float32" or "noise_predictor" not in params:
        return params
    dtype = jnp.dtype(weights_dtype)

    def convert(name: str, module):
        if not isinstance(module, dict):
            return module
        k = module.get("kernel")
        rest = {key: v for key, v in module.items() if key != "kernel"}
        if getattr(k, "ndim", 0) == 3:
            if name.startswith("ConvTranspose1dX2"):
                even, odd = conv_transpose_halves(k)
                return {**rest, "even_t": even.T.astype(dtype), "odd_t": odd.T.astype(dtype)}
            return {**rest, "kernel_t": k.reshape(-1, k.shape[-1]).T.astype(dtype)}
        return {key: convert(key, v) for key, v in module.items()}

    return {**params, "noise_predictor": convert("noise_predictor", params["noise_predictor"])}

