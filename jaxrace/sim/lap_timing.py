"""Measure flying laps in the full environment: lap time, fuel and tire used, at given start levels.

The strategy layer plans over laps; these measurements are what make its plans transfer to the full race.
Lap tables time lap 2 of a race from the grid (out_lap_then_flying_lap), with the fuel and tire levels set;
flying_lap starts `run_up` metres before the line at the expert's speed there (or on a given line), for
comparing lines. Timing runs from the line to the line, interpolated inside the step, in simulated seconds.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxrace.sim import expert, reference, resources
from jaxrace.sim import track as tracks
from jaxrace.sim.wrappers import ActionRepeat

RUN_UP = 150.0  # m before the line


def place_before_line(env, track, params, run_up=RUN_UP, track_id=None, line: expert.Line | None = None):
    """(state, expert profile): car 0 `run_up` m before the line, at the expert's fresh-tire speed there; with a
    `line` (expert.Line), on that line at its speed, and the profile returned is the line."""
    _, state = env.reset_on_track(jax.random.PRNGKey(0), track, params, track_id=track_id)
    profile = expert.speed_profile(track, params) if line is None else line
    xy, heading, idx = tracks.point_at(track, jnp.full((1,), -run_up))
    speed = profile[idx] if line is None else line.speed[idx]
    if line is not None:  # on the line, pointing along it (a car launched across its line slides off)
        points = reference.line_xy(track, line.offsets)
        here, ahead = points[idx], points[(idx + 1) % track.num_points]
        heading = jnp.arctan2(ahead[:, 1] - here[:, 1], ahead[:, 0] - here[:, 0])
        xy = xy + (here - track.xy[idx])
    car = state.car.replace(x=xy[:, 0], y=xy[:, 1], yaw=heading, speed=speed)
    s, lateral, index, _ = jax.vmap(tracks.project, (None, 0))(track, xy)
    race = state.race.replace(progress=jnp.full((1,), -run_up), s=s, lateral=lateral, index=index)
    return state.replace(car=car, race=race), profile


def with_levels(env, state, params, fuel, tire):
    """Set car 0's start levels; the launch speed drops with the grip of a worn set (the expert's own pace on
    it: launching a worn set at the fresh-tire speed would put it off the road)."""
    res = state.res.replace(fuel=jnp.full((1,), fuel), tire=jnp.full((1,), tire))
    grip, _, _ = resources.car_effects(res, env.config.resource_mode, params.car.mass, params.resources)
    return state.replace(res=res, car=state.car.replace(speed=state.car.speed * jnp.sqrt(grip)))


def expert_policy(params, profile, resource_mode: str = "physical"):
    """The scripted expert as a policy: act(state, obs, carry, box) -> (action (C, 4), carry)."""

    def act(state, obs, carry, box):
        return expert.expert_action(state, params, profile, box=box, resource_mode=resource_mode), carry

    return act, ()


def flying_lap(env, params, track, fuel, tire, *, box: bool = False, steps: int = 3000, run_up: float = RUN_UP,
               resource_mode: str = "physical", policy=None, repeat: int = 1, placed=None):
    """One flying lap (car 0) from a run-up. Returns dict of scalars: lap_time, fuel_used, tire_used, completed.

    policy: (act, carry0) with act(state, obs, carry, box) -> (action, carry); default the scripted expert.
    repeat: physics steps per decision (the policy's action repeat); `steps` counts physics steps.
    placed: a (state, profile) from place_before_line to reuse (e.g. one track map for a whole grid).
    With `box`, a stop is requested before the lap: its lap time includes the pit lane and the stop.
    """
    state, profile = place_before_line(env, track, params, run_up) if placed is None else placed
    state = with_levels(env, state, params, fuel, tire)
    policy = expert_policy(params, profile, resource_mode) if policy is None else policy
    trace = _drive(env, params, state, policy, steps, repeat, box_from=-jnp.inf if box else jnp.inf)
    return _timed_lap(trace, 0.0, track.length)


def out_lap_then_flying_lap(env, params, track, fuel, tire, *, box: bool = False, steps: int = 6000,
                            resource_mode: str = "physical", policy=None, repeat: int = 1, placed=None):
    """Lap 2 of a race from the grid (car 0), the way every lap after the first is driven in a race: lap 1 is
    the out-lap from a standing start, lap 2 is timed. The fuel and tire levels are set on the grid and set
    again as the car crosses the line into lap 2. Same returns and arguments as flying_lap; `placed`: a
    (grid state, expert profile) from place_on_grid.

    A run-up launched mid-lap puts the car on the centreline at the planned speed with no history: a driver
    whose line or braking differs from that plan (a racing-line driver, and the expert itself at a hairpin
    just before the line) goes off before the lap starts. From the grid the car arrives at the line as it
    does in a race, on its own line and with its own memory of the lap.
    """
    state, profile = place_on_grid(env, track, params) if placed is None else placed
    state = with_levels(env, state, params, fuel, tire)
    policy = expert_policy(params, profile, resource_mode) if policy is None else policy
    params = params.replace(race=params.race.replace(num_laps=3))  # the race goes on past the timed lap
    # a stop is asked for where a race's strategist asks, at the decision point before the pit section
    decide_at = track.length + track.pit_start - params.race.decision_distance
    trace = _drive(env, params, state, policy, steps, repeat, box_from=decide_at if box else jnp.inf,
                   levels_at=(track.length, fuel, tire))
    return _timed_lap(trace, track.length, 2.0 * track.length)


def place_on_grid(env, track, params):
    """(state, expert profile): the race's grid (car 0 on the line, at rest, fresh tires, a full tank)."""
    _, state = env.reset_on_track(jax.random.PRNGKey(0), track, params)
    return state, expert.speed_profile(track, params)


def _drive(env, params, state, policy, steps, repeat, *, box_from, levels_at=None):
    """Car 0 under `policy` for `steps` physics steps: a stop is requested from progress `box_from` on; with
    levels_at = (mark, fuel, tire) the levels are set again when the car first reaches progress `mark`.
    Returns the trace (progress, clock, fuel, tire, stop served) with the start state first."""
    act, carry0 = policy
    stepper = ActionRepeat(env, repeat)

    def body(c, _):
        state, carry = c
        box = jnp.where(state.race.progress[0] >= box_from, 1.0, 0.0)
        action, carry = act(state, env.observe(state, params), carry, box)
        before = state.race.progress[0]
        _, state, _, _, info = stepper.step(jax.random.PRNGKey(0), state, action, params)
        if levels_at is not None:
            mark, fuel, tire = levels_at
            now = (before < mark) & (state.race.progress[0] >= mark)
            res = state.res.replace(fuel=jnp.where(now, fuel, state.res.fuel),
                                    tire=jnp.where(now, tire, state.res.tire))
            state = state.replace(res=res)
        return (state, carry), (state.race.progress[0], state.race.race_time[0], state.res.fuel[0],
                                state.res.tire[0], info["pit_served"][0])

    init = (state.race.progress[0], state.race.race_time[0], state.res.fuel[0], state.res.tire[0], False)
    _, trace = jax.lax.scan(body, (state, carry0), None, steps // repeat)
    return tuple(jnp.concatenate([jnp.asarray(a)[None], b]) for a, b in zip(init, trace))


def _timed_lap(trace, start, end):
    """The lap from progress `start` to `end` of a trace: its time (interpolated inside the step, inf where it
    was not completed) and the fuel and tire it used (a stop's refill added back)."""
    progress, clock, fuel_t, tire_t, served = trace

    def crossing(mark):
        k = jnp.maximum(jnp.argmax(progress >= mark), 1)  # first step at or past the mark
        frac = (mark - progress[k - 1]) / jnp.maximum(progress[k] - progress[k - 1], 1e-9)
        return k, clock[k - 1] + frac * (clock[k] - clock[k - 1])

    k0, t0 = crossing(start)
    k1, t1 = crossing(end)
    completed = jnp.any(progress >= end)
    # a stop inside the lap: what it refilled is added back
    step = jnp.arange(served.shape[0])
    stopped = jnp.any(served & (step > k0) & (step <= k1))
    k_stop = jnp.argmax(served & (step > k0))

    def used(level):
        refilled = level[k0] - level[k_stop - 1] + level[k_stop] - level[k1]
        return jnp.where(stopped, refilled, level[k0] - level[k1])

    fuel_used, tire_used = used(fuel_t), used(tire_t)
    return {
        "lap_time": jnp.where(completed, t1 - t0, jnp.inf),
        "fuel_used": fuel_used,
        "tire_used": tire_used,
        "completed": completed,
        "fuel_end": fuel_t[k1],
        "tire_end": tire_t[k1],
    }


# Fuel burn is scaled down by this factor while a grid point is measured, and its use scaled back up: the lap
# then runs at the mass of its start level and never runs dry, so every grid point has a lap time, and
# running dry is left for the strategy layer to judge (fuel at lap start below the lap's use).
BURN_SCALE = 1e-3


def measure_lap_grid(env, params, track_pool, fuel_grid, tire_grid, *, steps: int = 6000, make_policy=None,
                     repeat: int = 1):
    """Flying laps over a (fuel x tire) grid, averaged over the tracks of a pool; plus the pit-lane loss. Each
    is lap 2 of a race from the grid (out_lap_then_flying_lap).

    make_policy: () -> (act, carry0) for out_lap_then_flying_lap (default: the scripted expert).
    Returns a dict of arrays: lap_time, fuel_used, tire_used (F, W), pit_loss (s a lap with a stop takes
    beyond the normal lap, not counting the stop itself), pit_time, lap_length (mean m), completed (F, W).
    """
    fuel_grid, tire_grid = jnp.asarray(fuel_grid), jnp.asarray(tire_grid)
    res = params.resources
    slow_burn = params.replace(
        resources=res.replace(fuel_per_mj=res.fuel_per_mj * BURN_SCALE, idle_burn=res.idle_burn * BURN_SCALE)
    )

    def one_track(track):
        placed = place_on_grid(env, track, params)  # one track map shared by every grid point
        policy = None if make_policy is None else make_policy()
        lap = functools.partial(out_lap_then_flying_lap, env, track=track, steps=steps, policy=policy, repeat=repeat,
                                placed=placed, resource_mode=env.config.resource_mode)

        def at(f, w):
            result = lap(slow_burn, fuel=f, tire=w)
            return {**result, "fuel_used": result["fuel_used"] / BURN_SCALE}

        grid = jax.vmap(lambda f: jax.vmap(lambda w: at(f, w))(tire_grid))(fuel_grid)
        stop = lap(params, fuel=1.0, tire=1.0, box=True)
        clean = lap(params, fuel=1.0, tire=1.0)
        return grid, stop["lap_time"] - clean["lap_time"] - params.race.pit_time

    grid, pit_loss = jax.vmap(one_track)(track_pool)
    done = grid["completed"]  # (T, F, W)
    count = jnp.maximum(done.sum(0), 1)
    every_track = done.all(0)
    # Where every track completed a grid point, its value is the plain mean over tracks. Where some failed
    # (a worn set, a weaker driver), the plain mean over the rest would say more about which tracks are left
    # than about the levels; there each track's value is taken relative to its own fresh, full lap (the last
    # grid point), averaged, and scaled back by the mean of those reference laps.
    ref_done = done[:, -1, -1]
    valid = done & ref_done[:, None, None]
    n_valid = jnp.maximum(valid.sum(0), 1)
    n_ref = jnp.maximum(ref_done.sum(), 1)

    def estimate(x):
        plain = jnp.where(done, x, 0.0).sum(0) / count
        ref = x[:, -1, -1]
        rel = jnp.where(valid, x / jnp.where(ref_done, ref, 1.0)[:, None, None], 0.0).sum(0) / n_valid
        scale = jnp.where(ref_done, ref, 0.0).sum() / n_ref
        return jnp.where(every_track, plain, rel * scale)

    lap_time = estimate(grid["lap_time"])
    measured = every_track | (valid.any(0))
    lap_time = jnp.where(measured, lap_time, 1.5 * jnp.max(jnp.where(measured, lap_time, 0.0)))

    def use(x):  # a grid point no track completed: the largest use measured (its lap: 1.5x the slowest)
        x = estimate(x)
        return jnp.where(measured, x, jnp.max(jnp.where(measured, x, 0.0)))

    stop_ok = jnp.isfinite(pit_loss)  # the lap with a stop and the clean lap both completed
    pit_loss = jnp.where(stop_ok, pit_loss, 0.0).sum() / jnp.maximum(stop_ok.sum(), 1)
    pit_loss = jnp.where(stop_ok.any(), pit_loss, jnp.nan)  # nothing measured: the table check refuses it
    return {
        "fuel_grid": fuel_grid,
        "tire_grid": tire_grid,
        "lap_time": lap_time,
        "fuel_used": use(grid["fuel_used"]),
        "tire_used": use(grid["tire_used"]),
        "completed": done.mean(0),
        "pit_loss": pit_loss.mean(),
        "pit_time": jnp.asarray(params.race.pit_time),
        "lap_length": track_pool.length.mean(),
    }
