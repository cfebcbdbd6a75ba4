"""Gymnasium adapter (extra `gym`): `import jaxrace.gym` registers `JaxRace-v0`.

`Race-v0` (jaxrace.make) as a Gymnasium Env: one car, camera frames as observations (the driver's view, HUD
included), the same four actions, the same keyword settings as `jaxrace.make("Race-v0", ...)` (so
`gymnasium.make("JaxRace-v0", **policy.env_overrides)` is the env a pretrained driver was trained in). Each call
runs one jitted env step on the host's default device, so this is for compatibility with gymnasium tooling, not
for speed: batched training vmaps the functional env.

    import gymnasium, jaxrace.gym
    env = gymnasium.make("JaxRace-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=0)   # obs: uint8 (64, 64, 3)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
"""

from __future__ import annotations

import functools

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from jaxrace.sim import registry, render
from jaxrace.sim.env import ACTION_SIZE
from jaxrace.sim.single_car import CarEnv

ENV_ID = "JaxRace-v0"
ENV_ID_MADE = "Race-v0"  # the registered env this adapter runs
INFO_KEYS = ("lap", "lap_time", "race_time", "fuel", "tire", "pit_stops", "speed", "off_track", "box_pending")


@functools.lru_cache(maxsize=8)
def _compiled(env: CarEnv, view: render.RenderConfig):
    """Jitted reset/step/render shared by every adapter instance of the same env (params are arguments)."""

    def step(key, state, action, params):
        frame, state, reward, terminated, info = env.step_env(key, state, action, params)
        truncated = env.is_truncated(state, params) & ~terminated
        return frame, state, reward, terminated, truncated, {k: info[k] for k in INFO_KEYS}

    def info_of(state):
        race, res = state.race, state.res
        return {
            "lap": race.laps_done[0],
            "lap_time": race.last_lap_time[0],
            "race_time": race.race_time[0],
            "fuel": res.fuel[0],
            "tire": res.tire[0],
            "pit_stops": race.pit_stops[0],
            "speed": state.car.speed[0],
            "off_track": jnp.abs(race.lateral[0]) > state.track.half_width[race.index[0]],
            "box_pending": race.box_pending[0],
        }

    return (jax.jit(env.reset_env), jax.jit(step), jax.jit(info_of),
            jax.jit(lambda state, params: env.render(state, params, view)))


def _made(overrides: dict):
    """registry.make("Race-v0", **overrides), the env kept per settings so instances share compiled functions."""
    try:
        key = tuple(sorted(overrides.items()))
        hash(key)
    except TypeError:  # e.g. an array among the overrides: built anew
        return registry.make(ENV_ID_MADE, **overrides)
    return _made_cached(key)


@functools.lru_cache(maxsize=8)
def _made_cached(key: tuple):
    return registry.make(ENV_ID_MADE, **dict(key))


def _to_python(info: dict) -> dict:
    out = {}
    for k, v in jax.device_get(info).items():
        v = np.asarray(v)
        out[k] = bool(v) if v.dtype == bool else int(v) if np.issubdtype(v.dtype, np.integer) else float(v)
    return out


class JaxRaceEnv(gymnasium.Env):
    """One car on a procedurally generated track; each reset draws one from the env's pool (`pool_size` tracks
    from `pool_seed`; pool_size=0 generates a new track at every reset), by the reset seed.

    Observation: Box(0, 255, (frame_size, frame_size, 3), uint8). Action: Box(4) = steer [-1, 1],
    throttle [0, 1], brake [0, 1], box (>= 0.5 asks for a pit stop). `info` carries lap, lap_time (last
    completed lap, s), race_time (simulated s), fuel, tire, pit_stops, speed, off_track, box_pending.
    One step holds the action for `action_repeat` physics steps (4 by default, as the drivers decide).
    `render()` (render_mode="rgb_array") returns a wider, larger view from the same renderer.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, render_mode: str | None = None, *, render_size: int = 256, **overrides):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self._env, self._params = _made(overrides)
        config = self._env.config
        view = render.RenderConfig(render_size, 2.0 * config.view_metres, True, config.texture_size, config.car_row)
        self._reset, self._step, self._info, self._render = _compiled(self._env, view)
        decision_s = float(self._params.race.dt) * self._env.action_repeat
        self.metadata = {**self.metadata, "render_fps": max(1, int(round(1.0 / decision_s)))}
        frame_size = config.frame_size
        self.observation_space = spaces.Box(0, 255, (frame_size, frame_size, 3), np.uint8)
        self.action_space = spaces.Box(
            low=np.array([-1.0, 0.0, 0.0, 0.0], np.float32), high=np.ones(ACTION_SIZE, np.float32), dtype=np.float32
        )
        self._state = None
        self._key = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # The JAX key comes from gymnasium's seeded generator: reset(seed=s) is reproducible, and later
        # resets without a seed continue the same stream (new tracks).
        key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**31 - 1)))
        key, self._key = jax.random.split(key)
        frame, self._state = self._reset(key, self._params)
        return np.array(frame), _to_python(self._info(self._state))

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float32).reshape(ACTION_SIZE)
        self._key, key = jax.random.split(self._key)
        frame, self._state, reward, terminated, truncated, info = self._step(key, self._state, action, self._params)
        return np.array(frame), float(reward), bool(terminated), bool(truncated), _to_python(info)

    def render(self):
        if self.render_mode is None or self._state is None:
            return None
        return np.array(self._render(self._state, self._params))

    def close(self):
        self._state = None


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="jaxrace.gym:JaxRaceEnv",
                       vector_entry_point="jaxrace.gym_vector:JaxRaceVectorEnv")
