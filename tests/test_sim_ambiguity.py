"""The state ambiguity is real: at the ambiguous moments, wrist views of different stages look the same.

Bound: mean absolute difference below 1 grey level (of 255) between the two stages' views
at the same arm pose, while moving to a different object changes the view by > 5 levels.
"""

import pytest

from sage_jax.sim import ambiguity

BOUND = 1.0
CONTRAST = 5.0


@pytest.mark.parametrize("views", [ambiguity.button_views, ambiguity.cloth_views, ambiguity.grasp_views],
                         ids=["pressed_vs_unpressed_button", "dry_vs_wet_cloth", "red_1_vs_red_2_grasp"])
@pytest.mark.parametrize("seed", [0, 1])
def test_views_of_different_stages_match(views, seed):
    v = views(seed)
    assert v["stage_a"] != v["stage_b"]
    assert ambiguity.mean_abs_diff(v["a"], v["b"]) < BOUND
    assert ambiguity.mean_abs_diff(v["a"], v["contrast"]) > CONTRAST


def test_expert_grasp_views_alike_within_colour():
    """Along expert episodes, the view between the fingers at a grasp depends on the colour, not the stage."""
    crop = lambda x: x[48:96, 28:68]  # noqa: E731  the block between the fingers (96 px view)
    same, cross = [], []
    for seed in (0, 1):
        g = [v for _, v in ambiguity.expert_grasp_views(seed)]
        same += [ambiguity.mean_abs_diff(crop(g[0]), crop(g[2])), ambiguity.mean_abs_diff(crop(g[1]), crop(g[3]))]
        cross += [ambiguity.mean_abs_diff(crop(g[0]), crop(g[1])), ambiguity.mean_abs_diff(crop(g[2]), crop(g[3]))]
    assert sum(same) / len(same) < 0.6 * sum(cross) / len(cross)
