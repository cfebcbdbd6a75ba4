"""One car against the clock behind gymnax 1.x's contract: `Race-v0` (the 64x64x3 camera frame) and
`RaceFeatures-v0` (the track-relative feature vector, no frames). Built by `jaxrace.make`.

The car, its physics and its resources are `RaceEnv`'s with one car; an action is Box(4) = steer [-1, 1],
throttle [0, 1], brake [0, 1], box (>= 0.5 asks for a pit stop), held for `action_repeat` physics steps (the
drivers decide every 4). The reward is a number (RaceEnv's car 0). Tracks come from the pool in the params
(`make`'s `pool_size`, seeded by `pool_seed`), so a reset gathers a stored track instead of generating and
rasterising one; with no pool every reset generates its own track.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxrace.sim import spaces
from jaxrace.sim.env import ACTION_SIZE, EnvConfig, EnvParams, RaceEnv
from jaxrace.sim.environment import Environment
from jaxrace.sim.wrappers import ActionRepeat

OBSERVATIONS = ("frame", "features")
ACTION_LOW = np.array([-1.0, 0.0, 0.0, 0.0], np.float32)
ACTION_HIGH = np.ones(ACTION_SIZE, np.float32)


class CarEnv(Environment):
    """One car; `observation` is "frame" ((H, W, 3) uint8, HUD included) or "features" ((F,) float32)."""

    def __init__(self, config: EnvConfig, params: EnvParams, observation: str = "frame", action_repeat: int = 1,
                 name: str | None = None):
        if config.num_cars != 1:
            raise ValueError(f"{type(self).__name__} drives one car, got num_cars={config.num_cars}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        if observation == "frame" and not config.frame_size:
            raise ValueError("a frame observation needs frame_size > 0")
        super().__init__(params, name)
        self.race_env = RaceEnv(config)
        self.config = config
        self.observation = observation
        self.action_repeat = action_repeat
        self._stepper = ActionRepeat(self.race_env, action_repeat)

    def _obs(self, obs):
        return obs.frame[0] if self.observation == "frame" else obs.features[0]

    def reset_env(self, key, params: EnvParams):
        obs, state = self.race_env.reset(key, params)
        return self._obs(obs), state

    def step_env(self, key, state, action, params: EnvParams):
        action = jnp.asarray(action, jnp.float32)
        if action.shape not in ((ACTION_SIZE,), (1, ACTION_SIZE)):
            raise ValueError(f"{self.name}'s action has shape ({ACTION_SIZE},) = [steer, throttle, brake, box], got "
                             f"{action.shape} (vmap the env over a batch)")
        action = action.reshape(1, ACTION_SIZE)
        obs, state, reward, _, info = self._stepper.step(key, state, action, params)
        info = {k: v[0] if jnp.ndim(v) else v for k, v in info.items()}
        return self._obs(obs), state, reward[0], info["terminated"], info

    def is_truncated(self, state, params: EnvParams):
        return state.step >= params.race.max_steps

    def observation_space(self, params=None):
        if self.observation == "frame":
            size = self.config.frame_size
            return spaces.box(0, 255, (size, size, 3), jnp.uint8)
        return spaces.box(-jnp.inf, jnp.inf, (self.race_env.num_features,), jnp.float32)

    def action_space(self, params=None):
        return spaces.box(jnp.asarray(ACTION_LOW), jnp.asarray(ACTION_HIGH), (ACTION_SIZE,), jnp.float32)

    @property
    def num_actions(self) -> int:
        return ACTION_SIZE

    def feature_names(self) -> tuple:
        return self.race_env.feature_names()

    def render(self, state, params=None, config=None):
        """(H, W, 3) uint8 view of the car (`config`: a render.RenderConfig with another size or zoom)."""
        params = self.default_params if params is None else params
        return self.race_env.render(state, params, config)[0]

    def state_on_track(self, key, track, params=None):
        """(obs, state) of a race started on a given track (e.g. a held-out one), not one from the pool."""
        params = self.default_params if params is None else params
        obs, state = self.race_env.reset_on_track(key, track, params)
        return self._obs(obs), state

