"""The lap-level races behind gymnax 1.x's contract: `Stint-v0` (compounds, fuel load, safety cars:
sim.stints.StintEnv) and `Strategy-v0` (box or stay out on a lap table: sim.strategy.StrategyEnv).

One step is one lap (the stint race adds a grid step that picks the start set and fill). Both races end by
the flag or a DNF, never by a time limit. Observations are levels in [0, 1]; actions are Discrete.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxrace.sim import spaces
from jaxrace.sim.environment import Environment


class LapEnv(Environment):
    """A lap-level race (`race`: a StintEnv or a StrategyEnv) with the gymnax 1.x API."""

    def __init__(self, race, params, num_actions: int, name: str | None = None):
        super().__init__(params, name)
        self.race = race
        self.config = race.config
        self._num_actions = int(num_actions)

    def reset_env(self, key, params):
        return self.race.reset(key, params)

    def step_env(self, key, state, action, params):
        obs, state, reward, terminated, info = self.race.step(key, state, jnp.asarray(action, jnp.int32), params)
        return obs, state, reward, terminated, info

    def observation_space(self, params=None):
        return spaces.box(0.0, 1.0, (self.race.obs_dim,), jnp.float32)

    def action_space(self, params=None):
        return spaces.discrete(self._num_actions)

    @property
    def num_actions(self) -> int:
        return self._num_actions
