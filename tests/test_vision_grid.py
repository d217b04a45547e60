"""model.vision.grid_channels: the vision encoder's Dense layer also reads its last feature map at every
position (sage_jax.models.vision.ResNetEncoder), beside the spatial-softmax keypoints."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sage_jax.models.sage import SAGE, ModelSpec, encode_frames, init_params, vision_encoder
from sage_jax.training.builder import model_spec_from_json, model_spec_to_json

SPEC = ModelSpec(cameras=("wrist",), proprio_dim=7, action_dim=7, num_stages=3, n_obs_steps=2, horizon=16,
                 vision_widths=(8, 16), vision_blocks=(1, 1), stem_kernel=3, stem_pool=False, num_keypoints=8,
                 vision_feature_dim=16, use_diffusion=False)


def _init(spec):
    return jax.jit(lambda r: init_params(SAGE(spec), r, {"wrist": (24, 24, 3)}))(jax.random.PRNGKey(0))


def test_the_grid_readout_adds_one_1x1_conv_and_widens_the_dense_layer():
    plain, grid = _init(SPEC)["vision_wrist"], _init(dataclasses.replace(SPEC, vision_grid_channels=4))["vision_wrist"]
    assert "GridConv" not in plain and grid["GridConv"]["kernel"].shape == (1, 1, 16, 4)
    # 24 px -> 12 (stem, stride 2) -> 12 -> 6 (the second stage, stride 2): 6 x 6 positions of 4 channels
    assert plain["Dense_0"]["kernel"].shape == (8 * 2, 16)
    assert grid["Dense_0"]["kernel"].shape == (8 * 2 + 6 * 6 * 4, 16)


def test_the_grid_sees_how_strongly_the_maps_respond_where_the_keypoints_cannot():
    # A keypoint is a softmax-weighted mean position: the same offset added to a map at every position
    # leaves it where it was. The grid readout sees the offset.
    x = jax.random.normal(jax.random.PRNGKey(1), (2, 6, 6, 16))
    shifted = x + jax.random.normal(jax.random.PRNGKey(2), (16,))  # the same at every position
    for channels, same in ((0, True), (4, False)):
        enc = vision_encoder(dataclasses.replace(SPEC, vision_grid_channels=channels))
        params = _init(dataclasses.replace(SPEC, vision_grid_channels=channels))["vision_wrist"]
        a, b = (enc.apply({"params": params}, v, method=type(enc).head) for v in (x, shifted))
        assert a.shape == (2, 16)
        assert np.allclose(a, b, atol=1e-5) == same, (channels, float(jnp.max(jnp.abs(a - b))))


def test_the_grid_readout_trains_and_recomputes_like_the_rest_of_the_encoder():
    spec = dataclasses.replace(SPEC, vision_grid_channels=4)
    params = _init(spec)
    images = {"wrist": jax.random.uniform(jax.random.PRNGKey(3), (3, 2, 24, 24, 3), minval=-1, maxval=1)}
    proprio = jax.random.normal(jax.random.PRNGKey(4), (3, 2, 7))

    def grads(s):
        loss = lambda p: jnp.sum(jnp.sin(encode_frames(SAGE(s), p, images, proprio)))  # noqa: E731
        return jax.jit(jax.grad(loss))(params)

    g0, g1 = grads(spec), grads(dataclasses.replace(spec, vision_remat=True))
    assert float(jnp.max(jnp.abs(g0["vision_wrist"]["GridConv"]["kernel"]))) > 0
    for a, b in zip(jax.tree.leaves(g0), jax.tree.leaves(g1)):
        np.testing.assert_allclose(b, a, rtol=0, atol=2e-6 * float(jnp.max(jnp.abs(a))) + 1e-7)


def test_a_spec_saved_before_the_grid_readout_loads_without_it():
    saved = model_spec_to_json(SPEC)
    del saved["vision_grid_channels"]
    assert model_spec_from_json(saved).vision_grid_channels == 0
    assert model_spec_from_json(model_spec_to_json(dataclasses.replace(SPEC, vision_grid_channels=4))) \
        .vision_grid_channels == 4


def test_the_config_key_reaches_the_spec_and_a_negative_count_names_it(synthetic_dataset):
    from configs_loader import load_config
    from sage_jax.training.builder import model_spec_from_config

    config = load_config("tiny.py")
    assert model_spec_from_config(config, synthetic_dataset).vision_grid_channels == 0
    config.model.vision.grid_channels = 8
    assert model_spec_from_config(config, synthetic_dataset).vision_grid_channels == 8
    config.model.vision.grid_channels = -1
    with pytest.raises(ValueError, match=r"model\.vision\.grid_channels=-1: expected 0"):
        model_spec_from_config(config, synthetic_dataset)
