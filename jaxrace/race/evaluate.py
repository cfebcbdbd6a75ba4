"""Race a trained driver on tracks it never saw, and compare its laps with the physical limit.

Pure functions (jit + vmap over tracks, raced in fixed blocks: jaxrace.race.blocks); the `jaxrace race` face
prints and writes. A race starts from the grid, full and fresh, and runs `laps` laps or until the car crashes,
stalls or hits the decision limit. The policy drives its mode (no exploration noise). Lap times are simulated
seconds. The limit is the forward-backward profile on the minimum-curvature line (jaxrace.sim.reference), a
flying lap; the driver's mean is therefore taken over its flying laps (every lap after the first) when it
completed two or more. Beside it: the minimum-lap-time line's limit, and the scripted expert (pure pursuit on
the centreline at its full pace, the race report's expert driver) raced on the same tracks from the same grid.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxrace.errors import ConfigError
from jaxrace.learn.artifacts import driver_actor, load_driver, saved_camera, saved_track_config
from jaxrace.learn.distributions import squashed_gaussian
from jaxrace.learn.networks import DriverActor, ResetLSTM, box_state_input, to_env_action
from jaxrace.race.blocks import in_blocks
from jaxrace.sim import expert, lap_timing, reference, resources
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
    min_time_limit_lap_time: jax.Array  # (R,) s, min-lap-time line's FB limit
    expert_lap_times: jax.Array  # (R, laps) s, the scripted expert's race on the same track; 0 = not completed
    path: jax.Array  # (R, T, 3) the driver's x, y (m) and speed (m/s) at each decision; NaN after the race
    expert_path: jax.Array  # (R, T', 2) the expert's x, y every `action_repeat` steps; NaN after its race
    line: jax.Array  # (R, N, 2) the min-curvature line's points


def _race_program(one):
    """one(track or race, driver params) vmapped over its first argument and jitted: in_blocks' program."""
    return jax.jit(jax.vmap(one, in_axes=(0, None)))


def held_out_track(seed, cfg: tracks.TrackConfig) -> tracks.Track:
    """The evaluation track of a seed: generate(PRNGKey(seed)), traceable. Training pools draw from split keys,
    so no pool track is one of these. Under vmap its last bits depend on the batch (the centreline's FFT
    smoothing): the tracks a report races come from held_out_tracks."""
    return tracks.generate(jax.random.PRNGKey(seed), cfg)


@functools.lru_cache(maxsize=8)
def _track_program(cfg: tracks.TrackConfig):
    return jax.jit(jax.vmap(lambda s: held_out_track(s, cfg)))


def held_out_tracks(seeds, cfg: tracks.TrackConfig) -> tracks.Track:
    """The held-out tracks of `seeds` (a leading axis of len(seeds)), generated in fixed blocks (in_blocks): a
    seed's track is the same to the last bit in every report, alone or among others."""
    return jax.tree_util.tree_map(jnp.asarray, in_blocks(_track_program(cfg), np.asarray(list(seeds), np.int32)))


def raced_track(seed: int, cfg: tracks.TrackConfig) -> tracks.Track:
    """The held-out track of one seed, as every report races it (held_out_tracks)."""
    return jax.tree_util.tree_map(lambda x: x[0], held_out_tracks([seed], cfg))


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


def path_point(state, action, next_state):
    """drive's default record: car 0's x, y and speed when it decides."""
    return jnp.stack([state.car.x[0], state.car.y[0], state.car.speed[0]])


DRIVE_CHUNK = 64  # decisions between checks of whether every race of a batch is over (None: never, one scan)


def drive(env: RaceEnv, act, carry, params, track, *, laps: int, repeat: int, decisions: int, box=None,
          safety_car=None, record=path_point):
    """Car 0 races `laps` laps from the grid under `act(state, obs, carry, box) -> (action, carry)`, a decision
    every `repeat` physics steps, for at most `decisions` decisions. safety_car: (first lap, lap after the last),
    0-based, of a safety car out in this race (None: none). record(state, action, next state) -> (k,): what the
    path keeps of each decision. Returns (final state, lap times (laps,), path (decisions, k): by default x, y,
    speed at each decision; NaN once the race is over).

    The decisions run in chunks of DRIVE_CHUNK until the race is over (vmapped: every race of the batch), not
    for the whole allowance: the allowance is generous (a few times a clean race), and a finished race would
    spend the rest of it frozen. The result is the same as running all `decisions`."""
    stepper = ActionRepeat(env, repeat)
    params = params.replace(race=params.race.replace(num_laps=laps))
    _, state = env.reset_on_track(jax.random.PRNGKey(0), track, params)
    if safety_car is not None:
        race = state.race
        state = state.replace(race=race.replace(sc_start=jnp.full_like(race.sc_start, safety_car[0]),
                                                sc_end=jnp.full_like(race.sc_end, safety_car[1])))
    obs = env.observe(state, params)

    def decide(c, _):
        state, obs, carry, done, lap_times, t = c
        over = done | (t >= decisions)  # a finished race, or one out of decisions, stays as it is
        env_action, carry = act(state, obs, carry, 0.0 if box is None else box)
        obs2, state2, _, done2, _ = stepper.step(jax.random.PRNGKey(0), state, env_action, params)
        point = jnp.where(over, jnp.nan, record(state, env_action, state2))
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(over, a, b), state, state2)
        obs = jax.tree_util.tree_map(lambda a, b: jnp.where(over, a, b), obs, obs2)
        k = state.race.laps_done[0]
        new_lap = (k > 0) & (lap_times[jnp.maximum(k - 1, 0)] == 0.0)
        lap_times = jnp.where(new_lap & (jnp.arange(laps) == k - 1), state.race.last_lap_time[0], lap_times)
        return (state, obs, carry, over | jnp.all(done2), lap_times, t + 1), point

    init = (state, obs, carry, jnp.zeros((), bool), jnp.zeros((laps,)), jnp.zeros((), jnp.int32))
    size = decisions if DRIVE_CHUNK is None else min(DRIVE_CHUNK, decisions)
    chunks = -(-decisions // size)
    point = jax.eval_shape(lambda c: decide(c, None)[1], init)
    path0 = jnp.full((chunks * size,) + point.shape, jnp.nan, point.dtype)

    def chunk(c):
        i, inner, path = c
        inner, points = jax.lax.scan(decide, inner, None, size)
        return i + 1, inner, jax.lax.dynamic_update_slice_in_dim(path, points, i * size, axis=0)

    def running(c):
        i, inner, _ = c
        return (i < chunks) & ~inner[3]

    _, (state, _, _, _, lap_times, _), path = jax.lax.while_loop(running, chunk, (jnp.zeros((), jnp.int32), init,
                                                                                   path0))
    return state, lap_times, path[:decisions]


@struct.dataclass
class DrivenRace:
    """A driver's race and the scripted expert's on one track, before the limits are timed from it."""

    laps_done: jax.Array  # laps completed by car 0
    distance: jax.Array  # m of progress from the start line
    lap_times: jax.Array  # (laps,) s; 0 where the lap was not completed
    race_time: jax.Array  # s on the race clock when the race ended
    crashed: jax.Array
    finished: jax.Array
    fuel: jax.Array  # at the end of the race
    tire: jax.Array
    path: jax.Array  # (T, 3) x, y, speed at each decision; NaN after the race
    expert_lap_times: jax.Array  # (laps,)
    expert_path: jax.Array  # (T', 2)


def drive_with_expert(env: RaceEnv, actor: DriverActor, actor_params, params, track, *, laps: int,
                      action_repeat: int, max_decisions: int, box=None,
                      expert_env: RaceEnv | None = None) -> DrivenRace:
    """One race of car 0 on `track` under the greedy pixel policy, and one of the scripted expert on the same
    track (in `expert_env`, an env without frames; default: `env`'s config without them)."""
    act, carry = driver_policy(actor, actor_params)
    state, lap_times, path = drive(env, act, carry, params, track, laps=laps, repeat=action_repeat,
                                   decisions=max_decisions, box=box)
    expert_laps, expert_path = race_expert(env, params, track, laps=laps, decisions=max_decisions * action_repeat,
                                           expert_env=expert_env)
    race = state.race
    return DrivenRace(laps_done=race.laps_done[0], distance=race.progress[0], lap_times=lap_times,
                      race_time=race.race_time[0], crashed=race.crashed[0], finished=race.finished[0],
                      fuel=state.res.fuel[0], tire=state.res.tire[0], path=path,
                      expert_lap_times=expert_laps, expert_path=expert_path[::action_repeat, :2])


def with_limits(env: RaceEnv, params, track, driven: DrivenRace) -> RaceReport:
    """The RaceReport of a DrivenRace: its limit lines on `track` timed at the fuel and tyre of its laps."""
    # The limit is timed at the mean fuel and tyre levels of the laps it is compared with (summarise: the flying
    # laps 2..n, or the first lap when there is no flying lap). Levels are not recorded per lap here, so they are
    # taken to fall in proportion to distance, from full and fresh at the start to the final state's levels (no
    # pit stop is asked for unless `box` is given; with one, this estimate is off).
    n = driven.laps_done
    middle = jnp.where(n >= 2, 0.5 * (1 + n), 0.5) * track.length  # m from the line to the laps' middle
    used = jnp.clip(middle / jnp.maximum(driven.distance, 1e-6), 0.0, 1.0)
    fuel = 1.0 - (1.0 - driven.fuel) * used
    tire = 1.0 - (1.0 - driven.tire) * used
    limits, offsets = reference.limit_lines(track, params, fuel=fuel, tire=tire,
                                            resource_mode=env.config.resource_mode,
                                            compound=params.resources.start_compound)
    return RaceReport(
        laps_done=driven.laps_done,
        distance=driven.distance,
        lap_times=driven.lap_times,
        race_time=driven.race_time,
        crashed=driven.crashed,
        finished=driven.finished,
        limit_lap_time=limits["min_curvature"],
        centreline_limit_lap_time=limits["centreline"],
        min_time_limit_lap_time=limits["min_time"],
        expert_lap_times=driven.expert_lap_times,
        path=driven.path,
        expert_path=driven.expert_path,
        line=reference.line_xy(track, offsets["min_curvature"]),
    )


def race_driver(env: RaceEnv, actor: DriverActor, actor_params, params, track, *, laps: int, action_repeat: int,
                max_decisions: int, box=None, expert_env: RaceEnv | None = None) -> RaceReport:
    """drive_with_expert and its limits (with_limits): the RaceReport of one track."""
    driven = drive_with_expert(env, actor, actor_params, params, track, laps=laps, action_repeat=action_repeat,
                               max_decisions=max_decisions, box=box, expert_env=expert_env)
    return with_limits(env, params, track, driven)


def race_expert(env: RaceEnv, params, track, *, laps: int, decisions: int, expert_env: RaceEnv | None = None,
                safety_car=None):
    """The scripted expert's race beside a driver's in `env`: (lap times (laps,), path (decisions, 3)). As in the
    race report it decides every physics step (`decisions` of them), in an env without frames (default: `env`'s
    config without them) and with the fixed steering ratio it was written for."""
    if expert_env is None:
        expert_env = RaceEnv(dataclasses.replace(env.config, frame_size=0, steer_grip=0.0))
    expert_params = params.replace(car=params.car.replace(steer_grip=expert_env.config.steer_grip))
    act, carry = lap_timing.expert_policy(expert_params, expert.speed_profile(track, expert_params),
                                         env.config.resource_mode)
    _, lap_times, path = drive(expert_env, act, carry, expert_params, track, laps=laps, repeat=1, decisions=decisions,
                               safety_car=safety_car)
    return lap_times, path


def delta_check(stem, seeds: list[int], laps: int = 3, sc_lap: int = 1) -> dict:
    """A driver export raced alone on held-out tracks with the safety car out for lap `sc_lap` (0-based; the
    delta applies from sim.race.DELTA_GRACE m into it): the seconds it drove above the delta, and its laps
    under and after the safety car beside the scripted expert's on the same tracks (which keeps to the delta
    by construction). Lap times are from the line; the grid lap is lap 0."""

    if not 0 <= sc_lap < laps:
        raise ConfigError(f"the safety car's lap must be one of the race's 0..{laps - 1}, got {sc_lap}")
    actor, params, meta = load_driver(Path(stem))
    track_cfg = saved_track_config(meta)
    env = RaceEnv(EnvConfig(num_cars=1, track=track_cfg, **saved_camera(meta)))
    env_params = env.default_params()
    repeat = meta["env"]["action_repeat"]
    max_decisions = int(laps * 3 * 60.0 / (env_params.race.dt * repeat))
    window = (sc_lap, sc_lap + 1)

    def one(track, actor_params):
        act, carry = driver_policy(actor, actor_params)
        state, lap_times, _ = drive(env, act, carry, env_params, track, laps=laps, repeat=repeat,
                                    decisions=max_decisions, safety_car=window)
        expert_laps, _ = race_expert(env, env_params, track, laps=laps, decisions=max_decisions * repeat,
                                     safety_car=window)
        return lap_times, state.race.sc_violation_s[0], state.race.crashed[0], expert_laps

    lap_times, violation, crashed, expert_laps = in_blocks(_race_program(one), held_out_tracks(seeds, track_cfg),
                                                           params)
    done = lap_times[:, sc_lap] > 0

    def mean(x, mask):
        return float(x[mask].mean()) if mask.any() else None

    return {
        "driver": str(stem) + ".npz", "seeds": [seeds[0], seeds[-1]] if len(seeds) > 1 else list(seeds),
        "laps_per_race": laps, "sc_lap": sc_lap, "delta_speed_m_s": float(env_params.race.sc_delta_speed),
        "tracks": len(seeds), "crashes": int(crashed.sum()),
        "sc_laps_completed": int(done.sum()),
        "violation_s": float(violation.sum()), "violation_s_per_sc_lap": float(violation.sum() / max(done.sum(), 1)),
        "sc_lap_time_s": mean(lap_times[:, sc_lap], done),
        "expert_sc_lap_time_s": mean(expert_laps[:, sc_lap], expert_laps[:, sc_lap] > 0),
        "per_track": {"violation_s": violation.round(3).tolist(), "lap_times_s": lap_times.round(3).tolist(),
                      "expert_lap_times_s": expert_laps.round(3).tolist()},
    }


def make_lap_check(meta: dict, seeds, laps: int = 3, lap_allowance_s: float = 90.0):
    """check(actor_params) -> {completion_rate, crashes, mean_lap_time_s, lap_time_ratio_expert}: the greedy
    driver a driver metadata describes (network, camera, tracks), raced alone on the tracks of `seeds`, in one
    program compiled once; for a learning curve during training. A race is cut off after `lap_allowance_s` of
    simulated time a lap. The expert's laps on the same tracks are raced once, here."""
    import numpy as np

    actor, _ = driver_actor(meta)
    track_cfg = saved_track_config(meta)
    env = RaceEnv(EnvConfig(num_cars=1, track=track_cfg, **saved_camera(meta)))
    params = env.default_params()
    repeat = meta["env"]["action_repeat"]
    decisions = int(laps * lap_allowance_s / (params.race.dt * repeat))
    pool = held_out_tracks(seeds, track_cfg)
    expert_laps = jax.jit(jax.vmap(lambda t: race_expert(env, params, t, laps=laps, decisions=decisions * repeat)[0]))
    _, expert_means = _flying_means(np.asarray(expert_laps(pool)))

    # one batch of all the seeds, not in_blocks: a curve is compared only with itself, on the same seeds, and
    # padding ten validation tracks to a block would double what each point costs the training
    def one(actor_params, track):
        act, carry = driver_policy(actor, actor_params)
        state, lap_times, _ = drive(env, act, carry, params, track, laps=laps, repeat=repeat, decisions=decisions)
        return lap_times, state.race.crashed[0]

    race = jax.jit(jax.vmap(one, in_axes=(None, 0)))

    def check(actor_params) -> dict:
        lap_times, crashed = (np.asarray(x) for x in race(actor_params, pool))
        mean_lap, means = _flying_means(lap_times)
        ratios = [d / e for d, e in zip(means, expert_means) if d is not None and e is not None]
        return {"completion_rate": float((lap_times > 0).sum() / lap_times.size), "crashes": int(crashed.sum()),
                "mean_lap_time_s": mean_lap, "lap_time_ratio_expert": float(np.mean(ratios)) if ratios else None}

    return check


def crash_census(stem, seeds, laps: int = 3) -> dict:
    """A driver export raced alone on many tracks (`held_out_track` of each seed), as a race starts (the grid,
    full, fresh mediums), greedy, `laps` laps; no expert and no limit lines, so a few hundred tracks take about
    a minute. Crashes are rare events (a few in a hundred races): twenty races cannot tell two drivers apart.
    Returns {races, crashed, crashed_seeds, laps_completed_pct, flying_lap_s (each track's mean flying lap,
    None where the race did not finish)}."""
    import numpy as np

    actor, params, meta = load_driver(Path(stem))
    track_cfg = saved_track_config(meta)
    env = RaceEnv(EnvConfig(num_cars=1, track=track_cfg, **saved_camera(meta)))
    env_params = env.default_params()
    repeat = meta["env"]["action_repeat"]
    decisions = int(laps * 96.0 / (env_params.race.dt * repeat))  # 96 s a lap: no clean lap is cut off

    def one(track, actor_params):
        act, carry = driver_policy(actor, actor_params)
        state, lap_times, _ = drive(env, act, carry, env_params, track, laps=laps, repeat=repeat,
                                    decisions=decisions)
        return state.race.crashed[0], state.race.laps_done[0], lap_times

    seeds = list(seeds)
    crashed, laps_done, lap_times = in_blocks(_race_program(one), held_out_tracks(seeds, track_cfg), params)
    finished = np.all(lap_times > 0, axis=1)
    flying = lap_times[:, 1:] if laps > 1 else lap_times
    return {"races": len(seeds), "crashed": int(crashed.sum()),
            "crashed_seeds": [s for s, c in zip(seeds, crashed) if c],
            "laps_completed_pct": 100.0 * float(laps_done.sum()) / (laps * len(seeds)),
            "flying_lap_s": [float(f.mean()) if ok else None for f, ok in zip(flying, finished)]}


def _flying_means(lap_times):
    """(the mean over every lap that counts, each track's mean or None): see _flying."""
    flying, mean = _flying(lap_times)
    return mean, [t[f].mean() if f.any() else None for t, f in zip(lap_times, flying)]


def summarise(report: RaceReport, laps: int) -> dict:
    """The numbers `jaxrace race` prints: completion, mean lap time, its ratio to the limit."""
    import numpy as np

    r = jax.tree_util.tree_map(np.asarray, report)
    # each track's mean over the laps that count (None where none was completed)
    mean_lap, driver_means = _flying_means(r.lap_times)
    expert_mean, expert_means = _flying_means(r.expert_lap_times)

    def per_track(references):
        return [None if d is None or ref is None else float(d / ref) for d, ref in zip(driver_means, references)]

    def mean(ratios):
        ratios = [x for x in ratios if x is not None]
        return float(np.mean(ratios)) if ratios else None

    per_track_ratio = per_track(r.limit_lap_time)
    vs_expert = per_track(expert_means)  # the driver against the expert on the same track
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
        "lap_time_ratio": mean(per_track_ratio),
        "min_time_limit_s": float(r.min_time_limit_lap_time.mean()),
        "lap_time_ratio_min_time": mean(per_track(r.min_time_limit_lap_time)),
        "expert_lap_time_s": expert_mean,
        "expert_completion_rate": float((r.expert_lap_times > 0).sum() / r.expert_lap_times.size),
        # mean over tracks of (the driver's mean flying lap / the expert's): < 1 = faster than the expert
        "lap_time_ratio_expert": mean(vs_expert),
        "per_track": {
            "laps_done": r.laps_done.tolist(),
            "lap_times_s": r.lap_times.round(3).tolist(),
            "limit_lap_time_s": r.limit_lap_time.round(3).tolist(),
            "lap_time_ratio": per_track_ratio,
            "min_time_limit_s": r.min_time_limit_lap_time.round(3).tolist(),
            "expert_lap_times_s": r.expert_lap_times.round(3).tolist(),
            "lap_time_ratio_expert": vs_expert,
        },
    }


def _flying(lap_times):
    """(which laps count (R, laps), their mean or None): the flying laps 2..n; the standing-start lap only where
    a race has no flying lap."""
    flying = lap_times > 0
    flying[:, 0] &= flying[:, 1:].sum(axis=1) == 0 if lap_times.shape[1] > 1 else True
    return flying, (float(lap_times[flying].mean()) if flying.any() else None)


def race_export(stem, seeds: list[int], laps: int = 3, compound: str = "medium") -> dict:
    """A driver export raced alone on held-out tracks of the kind it trained on, on fresh tyres of `compound`
    (the expert and the limits too); the summary of `summarise`."""
    return race_export_report(stem, seeds, laps, compound)[0]


def race_export_report(stem, seeds: list[int], laps: int = 3, compound: str = "medium"):
    """(summary, RaceReport on the host with a leading track axis, the TrackConfig raced): race_export with the
    paths (for the track map)."""
    fitted = resources.compound_index(compound)  # first: a bad name fails before any loading or compiling
    actor, params, meta = load_driver(Path(stem))
    env_meta = meta["env"]
    track_cfg = saved_track_config(meta)
    env = RaceEnv(EnvConfig(num_cars=1, track=track_cfg, **saved_camera(meta)))
    env_params = env.default_params()
    env_params = env_params.replace(resources=dataclasses.replace(env_params.resources, start_compound=fitted))
    repeat = env_meta["action_repeat"]
    # generous: 3x the limit-pace decisions for the race, so a slow but clean driver is not cut off
    max_decisions = int(laps * 3 * 60.0 / (env_params.race.dt * repeat))

    def one(track, actor_params):
        return drive_with_expert(env, actor, actor_params, env_params, track, laps=laps, action_repeat=repeat,
                                 max_decisions=max_decisions)

    def limits(track, driven):
        return with_limits(env, env_params, track, driven)

    # params as an argument, not a closure: no 6 MB constants in the program, and one compiled program (and
    # persistent-cache entry) serves every driver of the same architecture. The races go in blocks (a track's
    # race is the same alone and among others); the limit lines are exact solves, the same in any batch.
    pool = held_out_tracks(seeds, track_cfg)
    driven = in_blocks(_race_program(one), pool, params)
    report = jax.device_get(jax.jit(jax.vmap(limits))(pool, driven))
    summary = summarise(report, laps) | {"seeds": [seeds[0], seeds[-1]] if len(seeds) > 1 else seeds,
                                         "driver": str(stem) + ".npz", "compound": compound}
    return summary, report, track_cfg
