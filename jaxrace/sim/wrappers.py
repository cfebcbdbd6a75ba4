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

    The finished episode's last info is what `step` returns, plus info["final_obs"], its last observation
    (before the reset). The one auto-reset of every env here: the car race and the lap-level strategy env.
    Resets should be cheap: use a track pool (`RaceEnv.with_track_pool`) so a reset gathers a stored track
    instead of generating one.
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
        # What a truncated episode's value bootstrap needs: its real last observation.
        info = {**info, "final_obs": obs}
        obs_reset, state_reset = self.env.reset(k_reset, params)
        obs = tree_select(done, obs_reset, obs)
        state = tree_select(done, state_reset, state)
        return obs, state, reward, done, info


EVENTS = ("lap_completed", "pit_served", "decision_point", "shortcut", "invalid_action", "contact", "off_track")


class ActionRepeat:
    """Apply each action for `repeat` env steps (a decision every `repeat` physics steps).

    Rewards are summed; once the episode ends inside the repeat, the remaining sub-steps leave the state as
    it was, so nothing happens after the end. The observation is made once, after the last sub-step.
    """

    def __init__(self, env, repeat: int):
        if not isinstance(repeat, int) or repeat < 1:
            raise ValueError(f"ActionRepeat.repeat must be an integer >= 1, got {repeat!r}")
        self.env = env
        self.repeat = repeat

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, key, params):
        return self.env.reset(key, params)

    def step(self, key, state, action, params):
        keys = jax.random.split(key, self.repeat)
        _, state, reward, done, info = self.env.step(keys[0], state, action, params)

        def sub_step(carry, k):
            state, reward, done, info = carry
            _, new_state, r, d, new_info = self.env.step(k, state, action, params)
            state = tree_select(done, state, new_state)
            merged = tree_select(done, info, new_info)
            # One-step events must survive the repeat: a lap completed in the first sub-step still counts.
            for name in EVENTS:
                if name in info:
                    merged[name] = info[name] | (new_info[name] & ~done)
            info = merged
            reward = reward + jnp.where(done, 0.0, r)
            return (state, reward, done | d, info), None

        (state, reward, done, info), _ = jax.lax.scan(sub_step, (state, reward, done, info), keys[1:])
        return self.env.observe(state, params), state, reward, done, info


class RandomLevels:
    """Episodes start with fuel and tire levels drawn from U(lo, hi) (every car its own), not full and fresh.

    A driver trained only from fresh starts never sees a worn set; drawn start levels teach it to drive every
    state the strategist can leave it in (and make a lap table measured with it meaningful).
    """

    def __init__(self, env, fuel=(0.3, 1.0), tire=(0.05, 1.0)):
        self.env, self.fuel, self.tire = env, tuple(fuel), tuple(tire)
        for name, (lo, hi) in (("fuel", self.fuel), ("tire", self.tire)):
            if not 0.0 <= lo <= hi <= 1.0:
                raise ValueError(f"RandomLevels {name} range must satisfy 0 <= lo <= hi <= 1, got {(lo, hi)}")

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, key, params):
        k_env, k_fuel, k_tire = jax.random.split(key, 3)
        _, state = self.env.reset(k_env, params)
        shape = state.res.fuel.shape
        fuel = jax.random.uniform(k_fuel, shape, minval=self.fuel[0], maxval=self.fuel[1])
        tire = jax.random.uniform(k_tire, shape, minval=self.tire[0], maxval=self.tire[1])
        state = state.replace(res=state.res.replace(fuel=fuel, tire=tire))
        return self.env.observe(state, params), state

    def step(self, key, state, action, params):
        return self.env.step(key, state, action, params)
