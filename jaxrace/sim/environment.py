"""The gymnax 1.x contract, the base of every env `jaxrace.make` builds.

    obs, state = env.reset(key, params=None)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params=None)

`step` resets inside itself: when the episode ends, the returned obs and state are the next episode's and
`info["final_observation"]` is the last observation of the one that ended (what a truncated episode's value
bootstrap needs). `step_env` / `reset_env` are the raw transition and reset. `params=None` means
`env.default_params`, a property holding the params `make` built (track pool included), so it is built once.
Subclasses implement `reset_env`, `step_env`, `is_truncated`, the spaces and `num_actions`.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from jaxrace.sim.wrappers import tree_select


class Environment:
    """Stateless env with gymnax 1.x's API; every method is pure and jit/vmap friendly."""

    def __init__(self, default_params, name: str | None = None):
        self._default_params = default_params
        self._name = name or type(self).__name__

    @property
    def default_params(self):
        return self._default_params

    @property
    def name(self) -> str:
        return self._name

    def __repr__(self) -> str:
        return f"<jaxrace env {self.name}>"

    @partial(jax.jit, static_argnames=("self",))
    def reset(self, key: jax.Array, params=None):
        return self.reset_env(key, self.default_params if params is None else params)

    @partial(jax.jit, static_argnames=("self",))
    def step(self, key: jax.Array, state, action, params=None):
        params = self.default_params if params is None else params
        k_step, k_reset = jax.random.split(key)
        obs_step, state_step, reward, terminated, info = self.step_env(k_step, state, action, params)
        truncated = self.is_truncated(state_step, params)
        done = jnp.logical_or(terminated, truncated)
        # both branches are computed (a batched `done` would run both anyway): resets must be cheap (a pool)
        obs_reset, state_reset = self.reset_env(k_reset, params)
        obs = tree_select(done, obs_reset, obs_step)
        state = tree_select(done, state_reset, state_step)
        info = {**info, "terminated": terminated, "truncated": truncated, "final_observation": obs_step}
        return obs, state, reward, terminated, truncated, info

    # -- what each env supplies --------------------------------------------------------------------------
    def reset_env(self, key: jax.Array, params):
        raise NotImplementedError

    def step_env(self, key: jax.Array, state, action, params):
        """-> (obs, state, reward, terminated, info), no reset and no time limit."""
        raise NotImplementedError

    def is_truncated(self, state, params) -> jax.Array:
        return jnp.zeros((), bool)

    def observation_space(self, params=None):
        raise NotImplementedError

    def action_space(self, params=None):
        raise NotImplementedError

    @property
    def num_actions(self) -> int:
        """Discrete actions, or the dimension of a continuous action."""
        raise NotImplementedError
