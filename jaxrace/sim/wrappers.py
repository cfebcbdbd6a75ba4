"""Environment wrappers that keep the stateless (key, state, action, params) API."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxrace.sim import resources
from jaxrace.sim import track as tracks
from jaxrace.sim.car import GRAVITY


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

    def __init__(self, env, fuel=(0.3, 1.0), tire=(0.05, 1.0), compounds: bool = False):
        """compounds: each car's set is also drawn, uniformly from resources.COMPOUNDS (False: the env's)."""
        self.env, self.fuel, self.tire, self.compounds = env, tuple(fuel), tuple(tire), compounds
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
        res = state.res.replace(fuel=fuel, tire=tire)
        if self.compounds:  # its own key, folded off: the levels are drawn exactly as without it
            drawn = jax.random.randint(jax.random.fold_in(key, 0xC0), shape, 0, len(resources.COMPOUNDS))
            res = res.replace(compound=drawn.astype(res.compound.dtype))
        state = state.replace(res=res)
        return self.env.observe(state, params), state

    def step(self, key, state, action, params):
        return self.env.step(key, state, action, params)


class RandomStart:
    """With probability `share`, an episode starts anywhere on the lap instead of on the grid: car 0 at a
    uniformly drawn arc length, `lateral` m or less off the centreline, pointing along the road, at a speed that
    takes the next `sight` m of corners within `grip_share` of the grip (worn tyres included), times U(speed).

    From the grid, every corner but the first lies behind a lap of clean driving: a driver that crashes early
    meets turn 1 from a standstill again and again, and the corners at full speed rarely. The car starts as far
    behind the line as it is from it (negative progress, as on the grid), so the first crossing starts lap 1.
    Wrap it outside RandomLevels so the start speed sees the drawn tyre.
    """

    def __init__(self, env, share: float = 0.5, speed=(0.6, 1.0), lateral: float = 2.0, sight: float = 80.0,
                 grip_share: float = 0.8):
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"RandomStart.share must be in [0, 1], got {share}")
        if not 0.0 <= speed[0] <= speed[1] <= 1.0:
            raise ValueError(f"RandomStart.speed range must satisfy 0 <= lo <= hi <= 1, got {tuple(speed)}")
        self.env, self.share, self.speed = env, share, tuple(speed)
        self.lateral, self.sight, self.grip_share = lateral, sight, grip_share

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, key, params):
        k_env, k_use, k_s, k_lat, k_v = jax.random.split(key, 5)
        _, state = self.env.reset(k_env, params)
        track, car, race = state.track, state.car, state.race
        s0 = jax.random.uniform(k_s) * track.length
        xy, heading, _ = tracks.point_at(track, s0)
        xy = xy + jax.random.uniform(k_lat, minval=-self.lateral, maxval=self.lateral) * jnp.stack(
            [-jnp.sin(heading), jnp.cos(heading)])
        _, _, ahead = tracks.point_at(track, s0 + jnp.linspace(0.0, self.sight, 17))
        grip, _, _ = resources.car_effects(state.res, self.env.config.resource_mode, params.car.mass,
                                           params.resources)
        room = self.grip_share * params.car.mu * grip[0] * track.friction[ahead] * GRAVITY
        v_safe = jnp.min(jnp.sqrt(room / jnp.maximum(jnp.abs(track.curvature[ahead]), 1e-4)))
        speed = jnp.minimum(v_safe, params.car.top_speed) * jax.random.uniform(k_v, minval=self.speed[0],
                                                                                  maxval=self.speed[1])
        s, lateral, index, seg_heading = tracks.project(track, xy)
        moved = state.replace(
            car=car.replace(x=car.x.at[0].set(xy[0]), y=car.y.at[0].set(xy[1]), yaw=car.yaw.at[0].set(heading),
                            speed=car.speed.at[0].set(speed)),
            race=race.replace(progress=race.progress.at[0].set(s0 - track.length), s=race.s.at[0].set(s),
                              lateral=race.lateral.at[0].set(lateral), index=race.index.at[0].set(index),
                              heading_error=race.heading_error.at[0].set(
                                  (heading - seg_heading + jnp.pi) % (2 * jnp.pi) - jnp.pi)))
        state = tree_select(jax.random.uniform(k_use) < self.share, moved, state)
        return self.env.observe(state, params), state

    def step(self, key, state, action, params):
        return self.env.step(key, state, action, params)


class SafetyCarLaps:
    """With probability `share`, an episode has the safety car out for one of its first two laps (each as
    likely), the delta applying as in a race (sim.race: from DELTA_GRACE m into the lap).

    A race's safety car comes out from its second lap at the earliest, and a training episode is a lap or two,
    often started mid-lap: without this the driver would never see the flag before racing under it.
    """

    def __init__(self, env, share: float = 0.2):
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"SafetyCarLaps.share must be in [0, 1], got {share}")
        self.env, self.share = env, share

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, key, params):
        k_env, k_use, k_lap = jax.random.split(key, 3)
        _, state = self.env.reset(k_env, params)
        race = state.race
        start = jax.random.randint(k_lap, (), 0, 2)
        out = jax.random.uniform(k_use) < self.share
        sc_start = jnp.where(out, start, race.sc_start).astype(race.sc_start.dtype)
        sc_end = jnp.where(out, start + 1, race.sc_end).astype(race.sc_end.dtype)
        state = state.replace(race=race.replace(sc_start=jnp.broadcast_to(sc_start, race.sc_start.shape),
                                                sc_end=jnp.broadcast_to(sc_end, race.sc_end.shape)))
        return self.env.observe(state, params), state

    def step(self, key, state, action, params):
        return self.env.step(key, state, action, params)
