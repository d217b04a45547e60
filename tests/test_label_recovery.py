"""Recovery training of the auto-label model: windows that start one stage late (stale_previous_stage)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax

from sage_jax.models.state_transition import StateTransition, state_loss, state_recurrence
from sage_jax.training.builder import loss_config_from
from sage_jax.training.step import stale_previous_stage

from configs_loader import load_config


def test_stale_start_moves_mass_back_one_stage_and_runs_free():
    prev = jnp.asarray([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0.3, 0.7, 0], [0, 0, 0, 1.0]])
    own = jnp.zeros((4, 5), bool)
    late, own_late = stale_previous_stage(jax.random.PRNGKey(0), prev, own, 1.0)
    np.testing.assert_allclose(late, [[1, 0, 0, 0], [1, 0, 0, 0], [0.3, 0.7, 0, 0], [0, 0, 1, 0]], atol=1e-6)
    assert bool(own_late.all())  # a late window runs on its own estimates
    same, own_same = stale_previous_stage(jax.random.PRNGKey(0), prev, own, 0.0)
    np.testing.assert_array_equal(same, prev)
    assert not bool(own_same.any())
    some, own_some = stale_previous_stage(jax.random.PRNGKey(1), jnp.tile(prev[1:2], (400, 1)),
                                          jnp.zeros((400, 5), bool), 0.25)
    late_rows = np.asarray(some[:, 0] == 1.0)
    assert 0.15 < late_rows.mean() < 0.35
    np.testing.assert_array_equal(np.asarray(own_some[:, 0]), late_rows)


def test_only_the_autolabel_role_turns_it_on():
    assert loss_config_from(load_config("autolabel.py", "tiny")).stale_prev_prob == 0.25
    assert loss_config_from(load_config("autolabel.py", "tiny,stale=0")).stale_prev_prob == 0.0
    assert loss_config_from(load_config("autolabel.py", "tiny,encoder")).stale_prev_prob == 0.0
    assert loss_config_from(load_config("tiny.py")).stale_prev_prob == 0.0  # the policy's training is unchanged


def _episode(seg=10):
    """4 stages red, blue, red, blue; e_t = [red, blue, progress through the segment]: the count is not visible."""
    stage = np.repeat(np.arange(4), seg)
    colour = np.eye(2)[stage % 2]
    phase = np.tile(np.arange(seg) / seg, 4)[:, None]
    return stage, np.concatenate([colour, phase], 1).astype(np.float32)


def test_stale_windows_teach_catching_up_without_losing_the_count():
    stage, e = _episode()
    k, length = 4, 6
    net = StateTransition(num_stages=k, feature_dim=3, hidden_dim=32)
    params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, k)), jnp.zeros((1, 3)))
    q = np.eye(k, dtype=np.float32)[stage]
    starts = np.arange(len(stage) - length + 1)
    xs = jnp.asarray(np.stack([e[s:s + length] for s in starts]))
    ys = jnp.asarray(np.stack([q[s:s + length] for s in starts]))
    prev0 = jnp.asarray(np.stack([q[s - 1] if s else np.eye(k)[0] for s in starts]))
    tx = optax.adam(3e-3)

    def loss(p, rng):
        fn = lambda s, x: net.apply(p, s, x)  # noqa: E731
        first, own = stale_previous_stage(rng, prev0, jnp.zeros(ys.shape[:2], bool), 0.5)
        _, logits, _ = state_recurrence(fn, xs, first, ys, own)
        return state_loss(logits, ys)

    @jax.jit
    def step(p, o, rng):
        g = jax.grad(loss)(p, rng)
        u, o = tx.update(g, o, p)
        return optax.apply_updates(p, u), o

    opt = tx.init(params)
    for i in range(400):
        params, opt = step(params, opt, jax.random.PRNGKey(i))

    def run(first_stage, frames):
        fn = lambda s, x: net.apply(params, s, x)  # noqa: E731
        _, logits, _ = state_recurrence(fn, jnp.asarray(e[frames])[None], jnp.eye(k)[first_stage][None])
        return np.asarray(jnp.argmax(logits[0], -1))

    np.testing.assert_array_equal(run(0, np.arange(len(stage))), stage)  # on time: every stage, in order
    # Half-way through red_2 with the estimate still at blue_1: it catches up to red_2 (not red_1) ...
    mid_red2 = np.arange(25, 40)
    late = run(1, mid_red2)
    assert late[-1] == 3 and 0 not in late
    caught = late[: 5]
    assert (caught == 2).sum() >= 4, late
    # ... and started on time in red_2 it keeps the count.
    np.testing.assert_array_equal(run(2, np.arange(20, 30)), [2] * 10)
