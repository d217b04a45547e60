"""A `PolicyLike` backed by the scripted expert: for tests and for timing evaluation without a model.

It reads the simulator's privileged state (so it needs the env it acts in) and reports a
one-hot of the true stage as its stage estimate. With ``n_action_steps > 1`` the chunk
repeats the expert's action (a crude policy that still exercises chunk execution).
"""

from __future__ import annotations

import numpy as np

from sage_jax.policy_api import PolicyOutput, PolicySpec


class ExpertPolicy:
    def __init__(self, env, seed: int = 0, n_action_steps: int = 1, spec: PolicySpec | None = None):
        from sage_jax.sim import make_expert

        self.env = env
        self.expert = make_expert(env, seed=seed)
        self.spec = spec or env.spec.as_policy_spec(n_action_steps=n_action_steps)
        self.injected: list[int | None] = []

    def reset(self, seed: int | None = None) -> None:
        self.injected = []

    def step(self, observation, *, sample_chunk: bool, inject_stage: int | None = None) -> PolicyOutput:
        self.injected.append(inject_stage)
        probs = np.zeros(self.spec.num_stages, np.float32)
        probs[self.env.status()[0] % self.spec.num_stages] = 1.0
        chunk = None
        if sample_chunk:
            a = self.expert.act(observation)
            chunk = np.repeat(a[None], self.spec.n_action_steps, 0).astype(np.float32)
        return PolicyOutput(probs, chunk)
