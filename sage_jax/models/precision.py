"""Inference weight precision: the noise predictor's convolution kernels in bfloat16 or int8.

A guided chunk at batch 1 is bound by reading the UNet's weights once per denoising step
(260 MB in float32 for configs/dp_reference.py). Its Conv1d / ConvTranspose1d kernels hold ~94% of them
(the FiLM layers, the rest, are read once a chunk: `sage_jax.models.unet.block_films`).

- ``weights_dtype="bfloat16"`` stores every conv kernel in bfloat16 (122 MB for dp_reference); its
  matmuls run in bfloat16 with float32 accumulation.
- ``weights_dtype="int8"`` stores the kernels of at least `INT8_MIN_SIZE` weights in int8 with one float32
  scale per output channel, and the others in bfloat16 (dp_reference: 9 kernels, 44.6 M of the 61 M conv
  weights, in int8; 77 MB in all). Their matmuls quantize the activations row by row to int8 and
  accumulate in int32 (`sage_jax.models.layers.quantize_rows`): this CPU streams an int8 product's
  weights at the rate of a bfloat16 one's, half the bytes. The bound keeps the small kernels out, which
  carried most of the rounding error: on the dp_reference UNet (random weights) one call differs from
  float32 by 0.75 % (relative L2) this way, 2.9 % with every kernel in int8, 0.6 % in bfloat16.

Everything else (vision encoder, state transition network, the UNet's Dense layers, biases, GroupNorm,
activations) stays float32.

The kernels are also stored in the layout their matmul reads fastest, output channels first:
a Conv1d's ``kernel`` [K, C_in, C_out] becomes ``kernel_t`` [C_out, K * C_in], a ConvTranspose1dX2's
``kernel`` [4, C_in, C_out] becomes its two taps' halves ``even_t`` and ``odd_t`` [C_out, 2 * C_in]
(`sage_jax.models.layers` uses whichever it finds; an int8 one has its scale beside it as ``<name>_scale``).
On this machine's CPU a [8, 5120] x [5120, 1024] bfloat16 product whose weights come from memory takes
2.1 ms with the kernel as [K, N] and 0.96 ms as [N, K] (the product's input is made 2-D first: with a
3-D input XLA turns the kernel back to [K, N] with a copy); float32 is faster as [K, N], so float32
weights keep the training layout. A guided 10-step dp_reference chunk: 245 ms with bfloat16 kernels as
[K, N], 139 ms as [N, K].
Training always keeps float32 weights; this is a load-time choice of the Policy.
(jax is imported inside `inference_weights`, so the runtime can validate its flags without it.)
"""

from __future__ import annotations

WEIGHTS_DTYPES = ("float32", "bfloat16", "int8")
MATMUL_DTYPES = ("float32", "bfloat16")  # training: model.matmul_dtype (sage_jax.models.matmul)
# weights_dtype="int8": the kernels of at least this many weights in int8, the smaller ones in bfloat16
INT8_MIN_SIZE = 1 << 21


def check_matmul_dtype(matmul_dtype: str, *, name: str = "model.matmul_dtype") -> str:
    if matmul_dtype not in MATMUL_DTYPES:
        raise ValueError(f"{name}={matmul_dtype!r}: expected one of {', '.join(MATMUL_DTYPES)}")
    return matmul_dtype


def check_weights_dtype(weights_dtype: str, *, name: str = "weights_dtype") -> str:
    if weights_dtype not in WEIGHTS_DTYPES:
        raise ValueError(f"{name}={weights_dtype!r}: expected one of {', '.join(WEIGHTS_DTYPES)}")
    return weights_dtype


def inference_weights(params, weights_dtype: str = "float32", int8_min_size: int | None = None):
    """Params with the noise predictor's conv kernels in ``weights_dtype``, in the inference layout above
    (int8: the kernels of at least ``int8_min_size`` weights, default `INT8_MIN_SIZE`, the others
    bfloat16); float32 returns ``params`` as they are."""
    import jax.numpy as jnp

    from sage_jax.models.layers import conv_transpose_halves, quantize_rows

    check_weights_dtype(weights_dtype)
    if weights_dtype == "float32" or "noise_predictor" not in params:
        return params

    min_size = INT8_MIN_SIZE if int8_min_size is None else int8_min_size

    def store(name: str, kernel_t) -> dict:
        if weights_dtype == "int8" and kernel_t.size >= min_size:
            q, scale = quantize_rows(kernel_t)  # one scale per output channel
            return {name: q, name + "_scale": scale[:, 0]}
        return {name: kernel_t.astype(jnp.bfloat16)}

    def convert(name: str, module):
        if not isinstance(module, dict):
            return module
        k = module.get("kernel")
        rest = {key: v for key, v in module.items() if key != "kernel"}
        if getattr(k, "ndim", 0) == 3:
            if name.startswith("ConvTranspose1dX2"):
                even, odd = conv_transpose_halves(k)
                return {**rest, **store("even_t", even.T), **store("odd_t", odd.T)}
            return {**rest, **store("kernel_t", k.reshape(-1, k.shape[-1]).T)}
        return {key: convert(key, v) for key, v in module.items()}

    return {**params, "noise_predictor": convert("noise_predictor", params["noise_predictor"])}

