"""Batched Gymnasium adapter (extra `gym`): N `JaxRace-v0` cars stepped by one jitted, vmapped call.

`import jaxrace.gym` registers the vector entry point, so either of these gives a `JaxRaceVectorEnv`:

    import gymnasium, jaxrace.gym
    envs = gymnasium.make_vec("JaxRace-v0", num_envs=16, vectorization_mode="vector_entry_point")
    envs = jaxrace.gym_vector.JaxRaceVectorEnv(num_envs=16)
    obs, info = envs.reset(seed=0)          # obs: uint8 (16, 64, 64, 3)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())

Env i behaves exactly as `JaxRace-v0` reset with seed s + i (gymnasium's SyncVectorEnv convention), so a
vector run can be replayed car by car. Unlike `gymnasium.vector.SyncVectorEnv` over N single envs, a step is
one device call for the whole batch and one host transfer of its outputs; the env state never leaves the device.

`JaxRaceSB3VecEnv` (needs stable-baselines3) puts the same batched env behind SB3's `VecEnv` interface:

    from stable_baselines3 import PPO
    from jaxrace.gym_vector import JaxRaceSB3VecEnv
    PPO("CnnPolicy", JaxRaceSB3VecEnv(num_envs=16)).learn(10_000)
"""

from __future__ import annotations

import functools

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from jaxrace.errors import ConfigError
from jaxrace.gym import INFO_KEYS, JaxRaceEnv
from jaxrace.sim.env import ACTION_SIZE

SEED_BOUND = 2**31 - 1  # the single env draws each episode's JAX seed from [0, SEED_BOUND)


@functools.lru_cache(maxsize=8)
def _batched(reset_one, step_one, info_one, render_one):
    """Jitted batch reset/step/render built from the single env's jitted functions (shared per config).

    The step resets only the envs that just ended, one at a time in a device-side loop, instead of computing a
    reset (a frame rendered) for every env and selecting; with pool_size=0 a reset also generates and rasterises
    a track, hundreds of steps' worth.
    """

    def seeded_reset(seed, params):
        # The single env's key handling: PRNGKey(seed) splits into the reset key and the per-step key chain.
        key, chain = jax.random.split(jax.random.PRNGKey(seed))
        frame, state = reset_one(key, params)
        return frame, state, chain, info_one(state)

    def reset(seeds, params):
        frames, state, chain, info = jax.lax.map(lambda s: seeded_reset(s, params), seeds)
        return (state, chain), frames, info

    def step(carry, actions, next_seeds, params):
        state, chain = carry
        chain, keys = jnp.moveaxis(jax.vmap(jax.random.split)(chain), 1, 0)
        frames, state, reward, terminated, truncated, info = jax.vmap(step_one, (0, 0, 0, None))(
            keys, state, actions[:, None], params)
        done = terminated | truncated
        final_frames, final_info = frames, info  # the ended episodes' last observation and info (SAME_STEP)
        ended = jnp.nonzero(done, size=done.shape[0], fill_value=0)[0]

        def reset_ended(j, batch):
            i = ended[j]
            fresh = seeded_reset(next_seeds[i], params)
            return jax.tree_util.tree_map(lambda all_, one: all_.at[i].set(one), batch, fresh)

        # The cond keeps XLA from running a loop it can bound to <= 1 trip (N = 1) unconditionally, and skips
        # the loop's copy of the batch on the many steps where no episode ends.
        frames, state, chain, info = jax.lax.cond(
            jnp.any(done), lambda batch: jax.lax.fori_loop(0, jnp.sum(done), reset_ended, batch), lambda batch: batch,
            (frames, state, chain, info))
        return (state, chain), (frames, reward, terminated, truncated, info, final_info, final_frames)

    render = jax.vmap(render_one, (0, None))
    return jax.jit(reset), jax.jit(step, donate_argnums=0), jax.jit(lambda carry, params: render(carry[0], params))


class JaxRaceVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` independent `JaxRace-v0` cars (one per env, each on its own track) as one Gymnasium VectorEnv.

    Observations: uint8 (num_envs, frame_size, frame_size, 3); actions: float (num_envs, 4) = steer, throttle,
    brake, box per env; rewards float32 (num_envs,); terminated and truncated (the `max_steps` time limit) apart.
    `info` holds arrays (num_envs,) of the single env's keys (lap, lap_time, race_time, fuel, tire, pit_stops,
    speed, off_track, box_pending), each with gymnasium's `_key` mask.

    Autoreset: `AutoresetMode.SAME_STEP` (`metadata["autoreset_mode"]`). The step that ends an env's episode
    already returns the next episode's first observation and reset info for that env; the ended episode's last
    observation and info are in `info["final_obs"]` (object array, None for envs still running) and
    `info["final_info"]`, with masks `_final_obs` / `_final_info`. Same-step keeps every step one device call
    also for SB3, whose VecEnv convention is the same (gymnasium's observation wrappers want NEXT_STEP instead).

    Seeding: `reset(seed=s)` seeds env i with s + i exactly as `JaxRace-v0.reset(seed=s + i)` does (a NumPy
    generator per env, whose draws give each episode's JAX key), so the same seed gives the same batch; a list of
    num_envs seeds is also accepted; later resets and autoresets continue each env's own stream (new tracks).
    NaN or infinite action entries count as 0 (the env's rule, as in `JaxRace-v0`); out-of-range ones are clipped.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, **single_env_options):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        # The single env validates the options and holds the params and compiled functions this env batches.
        single = JaxRaceEnv(render_mode, **single_env_options)
        self._params = jax.device_put(single._params)  # on the device once, not sent with every step
        self._reset_fn, self._step_fn, self._render_fn = _batched(single._reset, single._step, single._info,
                                                                  single._render)
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": single.metadata["render_fps"]}
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = batch_space(single.observation_space, self.num_envs)
        self.action_space = batch_space(single.action_space, self.num_envs)
        self._carry = None  # (env states, step-key chains), on the device
        self._rngs = None  # one NumPy generator per env: the single env's np_random
        self._next_seeds = None  # (N,) each env's next episode seed, drawn ahead so the step can reset on device

    # -- gymnasium API -------------------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """New episodes (new tracks) in every env; `options` is accepted and ignored, as by the single env."""
        seeds = self._seed_list(seed)
        super().reset(seed=seeds[0] if isinstance(seed, int | np.integer) else None)
        if seeds is not None:
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        elif self._rngs is None:
            self._rngs = [seeding.np_random()[0] for _ in range(self.num_envs)]
        else:  # no seed: each env continues its own stream, whose next draw was taken ahead for the autoreset
            return self._start(self._next_seeds)
        return self._start(self._draw(range(self.num_envs)))

    def step(self, actions):
        frames, reward, terminated, truncated, info, final_info, final_frames = self._advance(actions)
        done = terminated | truncated
        infos = _with_masks(info, np.ones(self.num_envs, bool))
        if done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = final_frames[i].copy()
            infos.update(final_obs=final_obs, _final_obs=done, final_info=_with_masks(final_info, done),
                         _final_info=done)
        return frames, reward, terminated, truncated, infos

    def render(self):
        """Each env's wider view (render_mode="rgb_array"), as a tuple of uint8 frames."""
        if self.render_mode is None or self._carry is None:
            return None
        return tuple(np.array(jax.device_get(self._render_fn(self._carry, self._params))))

    def close_extras(self, **kwargs):
        self._carry = None

    # -- internals -----------------------------------------------------------------------------------------
    def _seed_list(self, seed):
        if seed is None:
            return None
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed) if isinstance(seed, list | tuple | np.ndarray) else None
        if seeds is None or len(seeds) != self.num_envs:
            raise ConfigError(f"seed must be an int or a list of {self.num_envs} ints (one per env), got {seed!r}")
        if all(s is None for s in seeds):
            return None
        if any(s is None for s in seeds):
            raise ConfigError(f"seed list must give every env a seed or none, got {seeds!r}")
        return [int(s) for s in seeds]

    def _draw(self, envs) -> np.ndarray:
        """Each env's next episode seed, the draw its single env makes at a reset."""
        return np.array([self._rngs[i].integers(0, SEED_BOUND) for i in envs], np.int32)

    def _start(self, first):
        self._carry, frames, info = self._reset_fn(first, self._params)
        self._next_seeds = self._draw(range(self.num_envs))  # drawn ahead: the step resets envs on the device
        frames, info = _writable(jax.device_get((frames, info)))
        return frames, _with_masks(info, np.ones(self.num_envs, bool))

    def _advance(self, actions):
        """One batched step: one device call, one host transfer of its outputs (the state stays on the device)."""
        if self._carry is None:
            raise ConfigError("call reset() before step()")
        actions = self._check_actions(actions)
        self._carry, out = self._step_fn(self._carry, actions, self._next_seeds, self._params)
        *out, final_frames = jax.device_get(out)
        frames, reward, terminated, truncated, info, final_info = _writable(out)
        ended = np.flatnonzero(terminated | truncated)
        if ended.size:  # the envs the step just reset used their next seed: draw the one after
            self._next_seeds[ended] = self._draw(ended)
        return frames, reward, terminated, truncated, info, final_info, final_frames

    def _check_actions(self, actions):
        expected = f"({self.num_envs}, {ACTION_SIZE}) = (num_envs, [steer, throttle, brake, box])"
        try:
            array = np.asarray(actions)
            if array.dtype.kind not in "biuf":
                array = array.astype(np.float32)  # e.g. an object array of numbers; strings fail here
        except (TypeError, ValueError):
            raise ConfigError(f"actions must be a float array of shape {expected}, got {actions!r:.80}") from None
        if array.shape != (self.num_envs, ACTION_SIZE):
            raise ConfigError(f"actions must have shape {expected}, got {array.shape}")
        return array.astype(np.float32, copy=False)


def _writable(tree):
    """Copies of the transferred arrays (NumPy views of device buffers are read-only), as gymnasium's envs give."""
    return jax.tree_util.tree_map(np.array, tree)


def _with_masks(info: dict, mask: np.ndarray) -> dict:
    """Gymnasium's vector info layout: every key's array beside a `_key` mask of the envs it is valid for."""
    out = {}
    for key in INFO_KEYS:
        out[key], out[f"_{key}"] = info[key], mask
    return out


# -- Stable-Baselines3 ---------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _sb3_vec_env_class():
    """Build the SB3 adapter on first use: stable-baselines3 (and torch) is an optional dependency."""
    try:
        from stable_baselines3.common.vec_env import VecEnv
    except ImportError as err:
        raise ImportError("JaxRaceSB3VecEnv needs stable-baselines3: pip install stable-baselines3") from err

    class JaxRaceSB3VecEnv(VecEnv):
        """SB3 `VecEnv` over a `JaxRaceVectorEnv`: each `step_wait` is one jitted device call for all envs.

        SB3 conventions: `done` = terminated or truncated, the returned observation is already the next
        episode's, `infos[i]` is the ended step's info with `terminal_observation` and `TimeLimit.truncated`, and
        `reset_infos[i]` the new episode's. The envs share one batched env, so `get_attr`/`set_attr`/`env_method`
        reach that env (the same value for every index) and no env is wrapped in a gymnasium wrapper. `seed(s)`
        takes effect at the next `reset()`, env i getting s + i as in SB3's own VecEnvs.
        """

        def __init__(self, num_envs: int = 1, render_mode: str | None = None, **single_env_options):
            self.venv = JaxRaceVectorEnv(num_envs, render_mode, **single_env_options)
            super().__init__(self.venv.num_envs, self.venv.single_observation_space, self.venv.single_action_space)
            self._actions = None

        def reset(self):
            seeds = None if all(s is None for s in self._seeds) else self._seeds
            obs, info = self.venv.reset(seed=seeds)
            self.reset_infos = _per_env(info)
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_async(self, actions):
            self._actions = actions

        def step_wait(self):
            frames, reward, terminated, truncated, info, final_info, final_frames = self.venv._advance(self._actions)
            done = terminated | truncated
            infos = _per_env(final_info)
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = final_frames[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                self.reset_infos[i] = {key: info[key][i].item() for key in INFO_KEYS}
            return frames, reward, done, infos

        def close(self):
            self.venv.close()

        def get_images(self):
            frames = self.venv.render()
            return [None] * self.num_envs if frames is None else list(frames)

        def get_attr(self, attr_name, indices=None):
            return [getattr(self.venv, attr_name)] * len(list(self._get_indices(indices)))

        def set_attr(self, attr_name, value, indices=None):
            setattr(self.venv, attr_name, value)

        def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
            result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
            return [result] * len(list(self._get_indices(indices)))

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(list(self._get_indices(indices)))

    JaxRaceSB3VecEnv.__module__ = __name__
    return JaxRaceSB3VecEnv


def _per_env(info: dict) -> list[dict]:
    """SB3's info layout: one dict of Python numbers per env."""
    return [dict(zip(INFO_KEYS, row)) for row in zip(*(info[key].tolist() for key in INFO_KEYS))]


def __getattr__(name):
    if name == "JaxRaceSB3VecEnv":  # lazily: importing this module must not need stable-baselines3
        return _sb3_vec_env_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
