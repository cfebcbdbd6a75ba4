"""Race a trained driver on tracks it never saw, and compare its laps with the physical limit.

Pure functions (jit + vmap over tracks); the `jaxrace race` face prints and writes. A race starts from the
grid, full and fresh, and runs `laps` laps or until the car crashes, stalls or hits the decision limit. The
policy drives its mode (no exploration noise). Lap times are simulated seconds. The limit is the
forward-backward profile on the minimum-curvature line (jaxrace.sim.reference), a flying lap; the driver's mean
is therefore taken over its flying laps (every lap after the first) when it completed two or more.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
from flax import struct

from jaxrace.learn.artifacts import load_driver, saved_track_config
from jaxrace.learn.distributions import squashed_gaussian
from jaxrace.learn.networks import DriverActor, ResetLSTM, box_state_input, to_env_action
from jaxrace.sim import reference
from jaxrace.sim import track as tracks
from jaxrace.sim.env import EnvConfig, RaceEnv
from jaxrace.sim.wrappers import ActionRepeat


@struct.dataclass
class RaceReport:
    laps_done: jax.Array  # (R,) laps completed by car 0
    distance: jax.Array  # (R,) m of progress along the track from the start line (negative: behind it)
    lap_times: jax.Array  # (R, laps) s; 0 where the lap was not completed
    race_time: jax.Array  # (R,) s on the race clock when the race ended
    crashed: jax.Array  # (R,) bool
    finished: jax.Array  # (R,) bool
    limit_lap_time: jax.Array  # (R,) s, min-curvature FB limit
    centreline_limit_lap_time: jax.Array  # (R,) s


def held_out_track(seed, cfg: tracks.TrackConfig) -> tracks.Track:
    """The evaluation track of a seed: generate(PRNGKey(seed)). Training pools draw from split keys, so no
    pool track is one of these."""
    return tracks.generate(jax.random.PRNGKey(seed), cfg)


def driver_policy(actor: DriverActor, actor_params):
    """The greedy pixel driver as a policy for car 0: (act(state, obs, carry, box) -> (action (1, 4), carry),
    initial carry). `box` (a number) is passed through as the action's box component."""

    def act(state, obs, carry, box):
        frames = obs.frame[None, :1]
        extra = box_state_input(state.race.box_pending[:1], jnp.asarray(box), actor.extra_inputs)[None]
        carry, mean, log_std = actor.apply(actor_params, carry, frames, jnp.zeros((1, 1), bool), extra)
        action = squashed_gaussian(mean[0], log_std).mode()
        return to_env_action(action, jnp.full((1,), box, action.dtype)), carry

    return act, ResetLSTM.initial_carry(1, actor.hidden)


def race_driver(env: RaceEnv, actor: DriverActor, actor_params, params, track, *, laps: int, action_repeat: int,
                max_decisions: int, box=None):
    """One race of car 0 on `track` under the greedy pixel policy. Returns a RaceReport for this track."""
    stepper = ActionRepeat(env, action_repeat)
    params = params.replace(race=params.race.replace(num_laps=laps))
    _, state = env.reset_on_track(jax.random.PRNGKey(0), track, params)
    obs = env.observe(state, params)
    act, carry = driver_policy(actor, actor_params)

    def decide(c, _):
        state, obs, carry, done, lap_times = c
        env_action, carry = act(state, obs, carry, 0.0 if box is None else box)
        obs2, state2, _, done2, _ = stepper.step(jax.random.PRNGKey(0), state, env_action, params)
        # a finished race stays finished: freeze the state once done
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state, state2)
        obs = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), obs, obs2)
        k = state.race.laps_done[0]
        new_lap = (k > 0) & (lap_times[jnp.maximum(k - 1, 0)] == 0.0)
        lap_times = jnp.where(new_lap & (jnp.arange(laps) == k - 1), state.race.last_lap_time[0], lap_times)
        return (state, obs, carry, done | jnp.all(done2), lap_times), None

    init = (state, obs, carry, jnp.zeros((), bool), jnp.zeros((laps,)))
    (state, _, _, _, lap_times), _ = jax.lax.scan(decide, init, None, max_decisions)
    race = state.race
    # The limit is timed at the mean fuel and tyre levels of the laps it is compared with (summarise: the flying
    # laps 2..n, or the first lap when there is no flying lap). Levels are not recorded per lap here, so they are
    # taken to fall in proportion to distance, from full and fresh at the start to the final state's levels (no
    # pit stop is asked for unless `box` is given; with one, this estimate is off).
    n = race.laps_done[0]
    middle = jnp.where(n >= 2, 0.5 * (1 + n), 0.5) * track.length  # m from the line to the laps' middle
    used = jnp.clip(middle / jnp.maximum(race.progress[0], 1e-6), 0.0, 1.0)
    fuel = 1.0 - (1.0 - state.res.fuel[0]) * used
    tire = 1.0 - (1.0 - state.res.tire[0]) * used
    # min_time_steps=0: the race reports the min-curvature and centreline limits only
    limits = reference.limit_lap_times(track, params, fuel=fuel, tire=tire, resource_mode=env.config.resource_mode,
                                       min_time_steps=0)
    return RaceReport(
        laps_done=race.laps_done[0],
        distance=race.progress[0],
        lap_times=lap_times,
        race_time=race.race_time[0],
        crashed=race.crashed[0],
        finished=race.finished[0],
        limit_lap_time=limits["min_curvature"],
        centreline_limit_lap_time=limits["centreline"],
    )


def summarise(report: RaceReport, laps: int) -> dict:
    """The numbers `jaxrace race` prints: completion, mean lap time, its ratio to the limit."""
    import numpy as np

    r = jax.tree_util.tree_map(np.asarray, report)
    done = r.lap_times > 0
    flying = done.copy()
    flying[:, 0] &= r.laps_done < 2  # the standing-start lap counts only where no flying lap exists
    mean_lap = float(r.lap_times[flying].mean()) if flying.any() else None
    per_track_ratio = [
        float(t[f].mean() / lim) if f.any() else None for t, f, lim in zip(r.lap_times, flying, r.limit_lap_time)
    ]
    ratios = [x for x in per_track_ratio if x is not None]
    return {
        "tracks": int(r.laps_done.shape[0]),
        "laps_per_race": laps,
        "completion_rate": float(r.laps_done.sum() / (laps * r.laps_done.shape[0])),
        "races_finished": int(r.finished.sum()),
        "crashes": int(r.crashed.sum()),
        "mean_lap_time_s": mean_lap,
        "limit_lap_time_s": float(r.limit_lap_time.mean()),
        "centreline_limit_lap_time_s": float(r.centreline_limit_lap_time.mean()),
        # mean over tracks of (the track's mean flying lap / its limit); null if no lap was completed
        "lap_time_ratio": float(np.mean(ratios)) if ratios else None,
        "per_track": {
            "laps_done": r.laps_done.tolist(),
            "lap_times_s": r.lap_times.round(3).tolist(),
            "limit_lap_time_s": r.limit_lap_time.round(3).tolist(),
            "lap_time_ratio": per_track_ratio,
        },
    }


def race_export(stem, seeds: list[int], laps: int = 3) -> dict:
    """A driver export raced alone on held-out tracks of the kind it trained on; the summary of `summarise`."""
    actor, params, meta = load_driver(Path(stem))
    env_meta = meta["env"]
    track_cfg = saved_track_config(meta)
    env = RaceEnv(EnvConfig(num_cars=1, track=track_cfg, frame_size=env_meta["frame_size"],
                            view_metres=env_meta["view_metres"]))
    env_params = env.default_params()
    repeat = env_meta["action_repeat"]
    # generous: 3x the limit-pace decisions for the race, so a slow but clean driver is not cut off
    max_decisions = int(laps * 3 * 60.0 / (env_params.race.dt * repeat))

    def one(actor_params, seed):
        track = held_out_track(seed, track_cfg)
        return race_driver(env, actor, actor_params, env_params, track, laps=laps, action_repeat=repeat,
                           max_decisions=max_decisions)

    # params as an argument, not a closure: no 6 MB constants in the program, and one compiled program (and
    # persistent-cache entry) serves every driver of the same architecture
    report = jax.jit(jax.vmap(one, in_axes=(None, 0)))(params, jnp.asarray(seeds))
    return summarise(report, laps) | {"seeds": [seeds[0], seeds[-1]] if len(seeds) > 1 else seeds,
                                      "driver": str(stem) + ".npz"}
