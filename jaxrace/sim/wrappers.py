"""Environment wrappers that keep the stateless (key, state, action, params) API."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def tree_select(pred, on_true, on_false):
    """Elementwise select between two pytrees by a scalar predicate (both sides are always computed:
    with a batched predicate a lax.cond would run both anyway, so we never pretend it skips work)."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


class AutoReset:
    """Start a new episode in the same step that ends one; the returned obs/state are the new episode's.

    The finished episode's last info is what `step` returns. Resets should be cheap: use a track pool
    (`RaceEnv.with_track_pool`) so a reset gathers a stored track instead of generating one.
    """

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, key, params):
        return self.env.reset(key, params)

    def step(self, key, state, action, params):
        k_step, k_reset = jax.random.split(key)
        obs, state, reward, done, info = self.env.step(k_step, state, action, params)
        obs_reset, state_reset = self.env.reset(k_reset, params)
        obs = tree_select(done, obs_reset, obs)
        state = tree_select(done, state_reset, state)
        return obs, state, reward, done, info
