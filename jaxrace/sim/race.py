"""Race logic: progress along the track, laps, the pit window, the race clock, termination.

Progress is the arc length driven along the centreline, unwrapped across laps. Each step the car is projected
onto the centreline; the change in the projected arc length counts only when it is physically possible for one
step. A jump (cutting across the infield, or being pushed across to another part of the track) moves the
reference point without credit, so the skipped road still has to be driven. Driving backwards lowers progress,
so crossing the line in reverse and again forwards is counted once. A lap ends when progress passes a
multiple of the lap length; the crossing time is interpolated inside the step.

The race clock is simulated time: dt per step, plus the pit time of each stop served. Never wall clock.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxrace.sim.track import Track


@struct.dataclass
class RaceParams:
    num_laps: int = 10
    dt: float = 0.02  # s per step (the source paper's 50 FPS)
    max_steps: int = 30_000  # time limit (truncation), steps
    pit_time: float = 15.0  # s added to the race clock per stop: the lane loss
    # a stop's service on top of the lane loss: refuelling, s per full tank added, and the tyre change
    refuel_time: float = 0.0
    tyre_change_time: float = 0.0
    pit_speed: float = 22.0  # m/s, pit-lane speed limit
    decision_distance: float = 60.0  # m before the pit section where the strategist is asked
    # m beyond the road edge: terminated. Kept under the track's grass gap so a car can never reach another
    # part of the road while the projection (a local search) still follows the part it left.
    off_track_limit: float = 5.0
    stall_speed: float = 0.5  # m/s: an empty tank below this speed has stopped the car
    grid_spacing: float = 8.0  # m between grid slots
    # driver reward
    progress_reward: float = 0.1  # per metre of progress
    time_cost: float = 0.1  # per second of race clock (pit time included)
    off_track_cost: float = 1.0  # per second on the grass
    crash_cost: float = 20.0  # once, when leaving the track for good
    # per second, per unit of `CarState.slide` (friction demand beyond the grip, as a share of it). Demand past
    # the circle buys nothing (the model clips it), so the cost leaves the fastest driving free; but at full
    # lock a corner's whole grip goes to cornering and the brakes do nothing, and a policy whose steering
    # saturates there runs wide. The default 0 leaves the reward as it was.
    slide_cost: float = 0.0
    # Safety car: at most one per race. It comes out at the line of a lap drawn at reset (each lap from the
    # second to the second-to-last, with probability sc_rate, the first one that comes up) and stays for a
    # whole number of laps drawn from [sc_min_laps, sc_max_laps]. Under it a car must stay within the delta
    # speed (the seconds above it are counted), and a stop costs sc_stop_share of its green cost, the field
    # being slow. sc_rate 0 (the default): no safety car ever.
    sc_rate: float = 0.0
    sc_min_laps: int = 2
    sc_max_laps: int = 3
    sc_delta_speed: float = 20.0  # m/s
    sc_stop_share: float = 0.35
    # driver reward: per second, per m/s above the delta under the safety car. Progress pays progress_reward
    # per metre, so a car 1 m/s over the delta earns 0.1 a second more: the cost is three times that
    delta_cost: float = 0.3
    # 0 (the default): fuel burns and tyres wear per metre driven, so a lap of a long circuit uses more of
    # both. > 0: a tank and a set are sized per lap of the circuit, as a series sizes a stint's fuel per
    # circuit: burn and wear are scaled by lap_sized_m / the track's length, so a lap of any circuit uses what
    # a lap this many metres long does (the stint race's tank holds the same laps on every track).
    lap_sized_m: float = 0.0


@struct.dataclass
class RaceState:
    progress: jax.Array  # (C,) m, unwrapped; 0 at the start line
    s: jax.Array  # (C,) m, projected arc length in [0, L)
    lateral: jax.Array  # (C,) m, signed offset from the centreline (left +)
    heading_error: jax.Array  # (C,) rad, car yaw minus road direction
    index: jax.Array  # (C,) int, nearest centreline point
    laps_done: jax.Array  # (C,) int
    lap_start_time: jax.Array  # (C,) s on the race clock
    last_lap_time: jax.Array  # (C,) s (0 until the first lap is done)
    race_time: jax.Array  # (C,) s
    pit_time_total: jax.Array  # (C,) s
    pit_stops: jax.Array  # (C,) int
    box_pending: jax.Array  # (C,) bool: a stop was requested and not yet served
    box_compound: jax.Array  # (C,) int: the set the pending stop fits (index into resources.COMPOUNDS; -1 same)
    box_fuel: jax.Array  # (C,) the tank level the pending stop fills to
    in_pit_lane: jax.Array  # (C,) bool: in the pit section on the way to or from a stop
    finished: jax.Array  # (C,) bool
    finish_time: jax.Array  # (C,) s (0 until finished)
    crashed: jax.Array  # (C,) bool: left the track for good
    stalled: jax.Array  # (C,) bool: out of fuel and stopped
    sc_start: jax.Array  # (C,) int: the safety car is out from this lap's start (the same for every car) ...
    sc_end: jax.Array  # (C,) int: ... to this one's (NO_SAFETY_CAR for both in a race without one)
    sc_violation_s: jax.Array  # (C,) s driven above the delta speed under the safety car


NO_SAFETY_CAR = 1 << 30
DELTA_TOLERANCE = 0.5  # m/s above the delta before a second counts as a violation
DELTA_GRACE = 150.0  # m into the safety car's first lap before the delta applies: room to slow down


def draw_safety_car(key, params: RaceParams):
    """(start lap, end lap) of the race's safety car (NO_SAFETY_CAR for both when none comes out)."""
    k_start, k_length = jax.random.split(key)
    rate = jnp.asarray(params.sc_rate, jnp.float32)
    u = jax.random.uniform(k_start, (), minval=1e-7, maxval=1.0)
    # the first of the laps 1, 2, ... whose coin comes up: a geometric draw
    first = 1 + jnp.floor(jnp.log(u) / jnp.log1p(-jnp.minimum(rate, 1.0 - 1e-6)))
    comes = (rate > 0) & (first <= params.num_laps - 2)
    start = jnp.where(comes, first, NO_SAFETY_CAR).astype(jnp.int32)
    length = jax.random.randint(k_length, (), params.sc_min_laps, params.sc_max_laps + 1)
    return start, jnp.where(comes, start + length, NO_SAFETY_CAR).astype(jnp.int32)


def safety_car_out(race: RaceState):
    """(C,) bool: the safety car is out for this car's current lap."""
    return (race.laps_done >= race.sc_start) & (race.laps_done < race.sc_end)


def init_race(progress, s, lateral, heading_error, index, sc=(NO_SAFETY_CAR, NO_SAFETY_CAR)) -> RaceState:
    zeros = jnp.zeros_like(progress)
    izeros = jnp.zeros(progress.shape, jnp.int32)
    false = jnp.zeros(progress.shape, bool)
    return RaceState(
        progress=progress,
        s=s,
        lateral=lateral,
        heading_error=heading_error,
        index=index,
        laps_done=izeros,
        lap_start_time=zeros,
        last_lap_time=zeros,
        race_time=zeros,
        pit_time_total=zeros,
        pit_stops=izeros,
        box_pending=false,
        box_compound=-jnp.ones(progress.shape, jnp.int32),
        box_fuel=jnp.ones_like(progress),
        in_pit_lane=false,
        finished=false,
        finish_time=zeros,
        crashed=false,
        stalled=false,
        sc_start=jnp.broadcast_to(jnp.asarray(sc[0], jnp.int32), progress.shape),
        sc_end=jnp.broadcast_to(jnp.asarray(sc[1], jnp.int32), progress.shape),
        sc_violation_s=zeros,
    )


def in_section(track: Track, s, start, end):
    return (s >= start) & (s <= end)


def crossed(track: Track, before, after, mark):
    """Forward passes of arc length `mark` (mod lap) between two unwrapped progress values."""
    lap = track.length
    return jnp.floor((after - mark) / lap) > jnp.floor((before - mark) / lap)


def wrap_arc(delta, length):
    return (delta + 0.5 * length) % length - 0.5 * length


def advance(
    race: RaceState,
    track: Track,
    *,
    s_new,
    lateral,
    heading_error,
    index,
    speed_before,
    speed_after,
    box_request,
    active,
    fuel_empty,
    params: RaceParams,
    service_time=0.0,
):
    """Progress, laps, pit service and clocks for one step. Returns (race, events). service_time: what a stop
    served this step adds to the lane loss (refuelling and the tyre change, per car)."""
    dt = params.dt
    half_width = track.half_width[0]
    # Progress: only what one step could have covered counts (see module docstring).
    delta = wrap_arc(s_new - race.s, track.length)
    reach = jnp.maximum(speed_before, speed_after) * dt * 4.0 + 2.0
    legit = (jnp.abs(delta) <= reach) & active
    progress = race.progress + jnp.where(legit, delta, 0.0)

    box_pending = race.box_pending | (box_request & active)
    in_pit = in_section(track, s_new, track.pit_start, track.pit_end)
    in_pit_lane = in_pit & (box_pending | race.in_pit_lane) & active
    served = crossed(track, race.progress, progress, track.pit_box) & box_pending & in_pit_lane
    # under the safety car the field is slow: a stop loses only a share of what it loses on a green lap
    stop_share = jnp.where(safety_car_out(race), params.sc_stop_share, 1.0)
    pit_added = jnp.where(served, (params.pit_time + service_time) * stop_share, 0.0)

    # Laps, with the crossing time interpolated inside the step.
    lap_count = jnp.floor(progress / track.length).astype(jnp.int32)
    lap_done = (lap_count > race.laps_done) & active
    line = lap_count.astype(progress.dtype) * track.length
    frac = jnp.clip((line - race.progress) / jnp.maximum(progress - race.progress, 1e-9), 0.0, 1.0)
    clock_before = race.race_time
    cross_time = clock_before + frac * dt
    last_lap_time = jnp.where(lap_done, cross_time - race.lap_start_time, race.last_lap_time)
    lap_start_time = jnp.where(lap_done, cross_time, race.lap_start_time)
    laps_done = jnp.where(lap_done, lap_count, race.laps_done)
    finished_now = lap_done & (laps_done >= params.num_laps)

    race_time = race.race_time + jnp.where(active, dt, 0.0) + pit_added
    # A finisher's clock stops at the line.
    race_time = jnp.where(finished_now, cross_time, race_time)
    crashed_now = (jnp.abs(lateral) > half_width + params.off_track_limit) & active
    stalled_now = fuel_empty & (speed_after < params.stall_speed) & active & ~finished_now

    decision = crossed(track, race.progress, progress, track.pit_start - params.decision_distance) & active
    into_lap = progress - laps_done.astype(progress.dtype) * track.length
    settled = (laps_done > race.sc_start) | (into_lap > DELTA_GRACE)
    under_delta_rule = safety_car_out(race) & settled & active
    over_delta = under_delta_rule & (speed_after > params.sc_delta_speed + DELTA_TOLERANCE)
    new_race = race.replace(
        progress=progress,
        s=s_new,
        lateral=lateral,
        heading_error=heading_error,
        index=index,
        laps_done=laps_done,
        lap_start_time=lap_start_time,
        last_lap_time=last_lap_time,
        race_time=race_time,
        pit_time_total=race.pit_time_total + pit_added,
        pit_stops=race.pit_stops + served.astype(jnp.int32),
        box_pending=box_pending & ~served,
        in_pit_lane=in_pit_lane,
        finished=race.finished | finished_now,
        finish_time=jnp.where(finished_now, cross_time, race.finish_time),
        crashed=race.crashed | crashed_now,
        stalled=race.stalled | stalled_now,
        sc_violation_s=race.sc_violation_s + jnp.where(over_delta, dt, 0.0),
    )
    events = dict(
        progress_delta=jnp.where(legit, delta, 0.0),
        shortcut=(~legit) & active,
        pit_served=served,
        pit_added=pit_added,
        lap_completed=lap_done,
        decision_point=decision,
        clock_delta=race_time - clock_before,
        crashed_now=crashed_now,
        delta_excess=jnp.where(under_delta_rule, jnp.maximum(speed_after - params.sc_delta_speed, 0.0), 0.0),
    )
    return new_race, events


def positions(race: RaceState):
    """Race position (1 = leading) per car: finishers by finish time, then the rest by progress."""
    fin, ft, prog = race.finished, race.finish_time, race.progress
    n = fin.shape[0]
    idx = jnp.arange(n)
    fin_i, fin_j = fin[:, None], fin[None, :]
    ahead = (
        (fin_j & ~fin_i)
        | (fin_j & fin_i & ((ft[None, :] < ft[:, None]) | ((ft[None, :] == ft[:, None]) & (idx[None] < idx[:, None]))))
        | (
            ~fin_j
            & ~fin_i
            & ((prog[None, :] > prog[:, None]) | ((prog[None, :] == prog[:, None]) & (idx[None] < idx[:, None])))
        )
    )
    return 1 + jnp.sum(ahead, axis=1)
