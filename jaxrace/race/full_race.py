"""The two layers racing together in the full environment: the source paper's Algorithm 1, in simulated time.

Every decision (an action held for `repeat` physics steps) each car's driver acts; when a car passes its
decision point (`decision_distance` before the pit section) its strategist reads fuel, tire and laps left and
says stay out or box; a box call latches in the env, which serves the stop in the pit section (+pit_time,
refill). The race clock is the env's simulated clock, so T_total = T_drive + sum(T_pit) holds exactly.

Strategies are data (`PitStrategy`), so one compiled program races the learned strategist, fixed thresholds and
open-loop plans side by side (vmap over strategies and tracks). Drivers are static per car: the learned pixel
driver ("learned") or the scripted expert ("expert"). The loop is a `while_loop` over chunks of decisions that
stops once every race in the batch is over (under vmap it runs until the slowest one ends).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from jaxrace.learn.distributions import squashed_gaussian
from jaxrace.learn.networks import PitMLP, ResetLSTM, box_state_input, to_env_action
from jaxrace.sim import expert, pit_wall
from jaxrace.sim.env import RaceEnv
from jaxrace.sim.observe import strategist_obs
from jaxrace.sim.race import draw_safety_car, positions
from jaxrace.sim.stints import StintConfig
from jaxrace.sim.wrappers import ActionRepeat

LEARNED, THRESHOLD, PLAN = 0, 1, 2
DRIVERS = ("learned", "expert")


@struct.dataclass
class PitStrategy:
    """A strategist as numbers: kind LEARNED (the pit MLP, greedy), THRESHOLD (box when min(fuel, tire) at the
    decision is below theta) or PLAN (box on lap k where plan[k]). Leading axes batch strategies."""

    kind: jax.Array
    theta: jax.Array
    plan: jax.Array  # (laps,) bool

    @staticmethod
    def learned(laps: int) -> PitStrategy:
        return PitStrategy(jnp.asarray(LEARNED), jnp.asarray(0.0), jnp.zeros((laps,), bool))

    @staticmethod
    def threshold(theta, laps: int) -> PitStrategy:
        return PitStrategy(jnp.asarray(THRESHOLD), jnp.asarray(theta, jnp.float32), jnp.zeros((laps,), bool))

    @staticmethod
    def fixed_plan(plan) -> PitStrategy:
        plan = jnp.asarray(plan).astype(bool)
        return PitStrategy(jnp.asarray(PLAN), jnp.asarray(0.0), plan)

    @staticmethod
    def never(laps: int) -> PitStrategy:
        return PitStrategy.fixed_plan(jnp.zeros((laps,), bool))


def stack(strategies) -> PitStrategy:
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *strategies)


@struct.dataclass
class RaceLog:
    """One race, per car (leading axis C). Lap arrays are (C, laps); zero where a lap was not completed."""

    lap_time: jax.Array  # s, line to line (the first from the standing start)
    fuel_at_line: jax.Array  # level when the lap was completed
    tire_at_line: jax.Array
    compound: jax.Array  # int: the set (index into sim.resources.COMPOUNDS) the lap ended on
    fuel_added: jax.Array  # tanks a stop in this lap put in
    pitted: jax.Array  # bool: a stop was served in this lap
    box_called: jax.Array  # bool: the strategist called the car in at this lap's decision point
    laps_done: jax.Array  # (C,)
    race_time: jax.Array  # (C,) s: T_total for a finisher (the clock stops at the line)
    pit_time: jax.Array  # (C,) s: sum of T_pit
    stops: jax.Array  # (C,)
    finished: jax.Array  # (C,) bool
    crashed: jax.Array  # (C,) bool
    stalled: jax.Array  # (C,) bool: ran dry
    position: jax.Array  # (C,) at the end (finishers by finish time, then by distance)
    progress: jax.Array  # (C,) m
    decisions: jax.Array  # () decisions taken until the race was over
    sc_start: jax.Array  # (C,) first lap (0-based) under the safety car (sim.race.NO_SAFETY_CAR: none came out)
    sc_end: jax.Array  # (C,) the lap after its last
    sc_violation_s: jax.Array  # (C,) s driven above the safety car's delta
    trace: dict  # (K, C) every `trace_every` decisions: race_time, fuel, tire, progress, speed, pit_served
    # With make_race(snapshots=M): car, resources and race state at each decision of one chosen lap (M, C, ...)
    # and how many were kept, enough to re-render that lap at any size afterwards (jaxrace.race_gif).
    snapshots: dict | None = None


def box_decision(strategy: PitStrategy, obs, laps_done, pit_net: PitMLP | None, pit_params, obs_dim: int = 3):
    """(C,) bool: each car's call at its decision point (strategy has a leading car axis); the learned
    strategist reads the first `obs_dim` features of obs."""
    laps = strategy.plan.shape[-1]
    threshold = jnp.minimum(obs[:, 0], obs[:, 1]) < strategy.theta
    plan = jnp.take_along_axis(strategy.plan, jnp.clip(laps_done, 0, laps - 1)[:, None], axis=1)[:, 0]
    if pit_net is None:
        learned = jnp.zeros_like(threshold)
    else:
        logits, _ = pit_net.apply(pit_params, obs[:, :obs_dim])
        learned = jnp.argmax(logits, axis=-1) == 1
    return jnp.where(strategy.kind == LEARNED, learned, jnp.where(strategy.kind == THRESHOLD, threshold, plan))


def green_rates(obs, held, race, asked):
    """(obs, held): a lap-table strategist's features with the lap's fuel, wear and pace (features 3-5) those of
    the last green lap while the safety car is out. Behind it a lap burns and wears far less and takes far
    longer; read as the car's pace, that says the stint can run on, and a car that never stops crashes on
    worn tyres. held: (C, 3), updated at each green decision."""
    under = (race.laps_done >= race.sc_start) & (race.laps_done < race.sc_end)
    measured = obs[:, 3:6]
    held = jnp.where((asked & ~under)[:, None], measured, held)
    return obs.at[:, 3:6].set(jnp.where(under[:, None], held, measured)), held


def make_race(env: RaceEnv, drivers: tuple, *, laps: int, repeat: int, max_decisions: int, actor=None,
              pit_net: PitMLP | None = None, pit_obs_dim: int = 3, trace_every: int = 10, expert_pace: float = 1.0,
              snapshots: int = 0, stint: StintConfig | None = None, stint_policy=None):
    """race(track, params, strategy, actor_params, pit_params, track_id) -> RaceLog, pure (jit/vmap it).

    drivers: one of DRIVERS per car (static). max_decisions: the race's allowance, shared out by lap: the race is
    over (timed out) once the leader has taken (laps done + 1) x max_decisions / laps decisions. snapshots: keep
    the states of up to this many decisions of lap `snapshot_lap` (0-based, car 0's lap in progress) for a video.
    strategy: a PitStrategy with a leading car axis. sc_key: the key of the race's safety-car draw (at
    params.race.sc_rate; None: the env's reset draw, the same on every track). With frames on, pass `track_id`
    into a pool whose maps are in `params.textures` (see `RaceEnv.with_track_pool`): a race batch then shares one
    copy of each map instead of carrying its own.

    stint, stint_policy: a strategist of the stint race (sim.stints) decides every car's stops instead of
    `strategy`: the start set and load on the grid, and at each decision point stay out or box with a compound
    and a fill, read through the pit wall (sim.pit_wall). stint_policy(pit_params, obs (13,), state) -> action
    (e.g. the stint MLP's argmax, the expectimax table, a plan); stint.race_laps must be `laps`.
    """
    num_cars = env.config.num_cars
    if len(drivers) != num_cars or any(d not in DRIVERS for d in drivers):
        raise ValueError(f"drivers must name one of {DRIVERS} for each of the env's {num_cars} cars, got {drivers}")
    learned_cars = tuple(c for c, d in enumerate(drivers) if d == "learned")
    if learned_cars and actor is None:
        raise ValueError("a learned driver needs the actor network")
    if learned_cars and not env.config.frame_size:
        raise ValueError("a learned driver needs frames: EnvConfig.frame_size > 0")
    if stint is not None and (stint.race_laps != laps or stint_policy is None):
        raise ValueError(f"a stint strategist needs stint_policy and a StintConfig of the race's {laps} laps, "
                         f"got race_laps {stint.race_laps}")
    stepper = ActionRepeat(env, repeat)
    chunks = int(math.ceil(max_decisions / trace_every))
    lap_allowance = int(math.ceil(max_decisions / laps))  # decisions a lap may take on average, cumulatively
    resource_mode = env.config.resource_mode

    def race(track, params, strategy: PitStrategy, actor_params=None, pit_params=None, track_id=None,
             snapshot_lap=0, sc_key=None) -> RaceLog:
        params = params.replace(race=params.race.replace(num_laps=laps, max_steps=chunks * trace_every * repeat + 1))
        _, state = env.reset_on_track(jax.random.PRNGKey(0), track, params, track_id)
        if sc_key is not None:  # this race's own safety-car draw (every strategy raced with the key sees it)
            start, end = draw_safety_car(sc_key, params.race)
            state = state.replace(race=state.race.replace(sc_start=jnp.full_like(state.race.sc_start, start),
                                                          sc_end=jnp.full_like(state.race.sc_end, end)))
        wall0 = svc0 = None
        if stint is not None:  # the grid decision: the start set and load
            grid_obs, grid_state = pit_wall.grid_view(state, stint)
            _, compound, fill = pit_wall.service(
                jax.vmap(stint_policy, in_axes=(None, 0, 0))(pit_params, grid_obs, grid_state), stint)
            state = state.replace(res=state.res.replace(compound=compound, fuel=fill.astype(state.res.fuel.dtype)))
            wall0 = pit_wall.start(state.res, stint)
            svc0 = (jnp.full((num_cars,), -1, jnp.int32), jnp.ones((num_cars,)))
        profile = expert.speed_profile(track, params)
        carry0 = ResetLSTM.initial_carry(len(learned_cars), actor.hidden) if learned_cars else ()
        idx = jnp.asarray(learned_cars, jnp.int32)

        def act(state, obs, carry, box, svc):
            action = expert.expert_action(state, params, profile, box=box, pace=expert_pace,
                                          resource_mode=resource_mode)
            if learned_cars:
                frames = obs.frame[idx][None]
                extra = box_state_input(state.race.box_pending[idx], box[idx], actor.extra_inputs)[None]
                carry, mean, log_std = actor.apply(actor_params, carry, frames, jnp.zeros((1, len(learned_cars)), bool),
                                                   extra)
                controls = to_env_action(squashed_gaussian(mean[0], log_std).mode(), box[idx])
                action = action.at[idx].set(controls)
            if svc is not None:  # the service the stint strategist's call asks for
                action = jnp.concatenate([action, svc[0][:, None].astype(action.dtype), svc[1][:, None]], axis=1)
            return action, carry

        zeros = jnp.zeros((num_cars, laps))
        log0 = dict(lap_time=zeros, fuel=zeros, tire=zeros, compound=zeros.astype(jnp.int32),
                    pitted=zeros.astype(bool), called=zeros.astype(bool), added=zeros)
        trace0 = {name: jnp.zeros((chunks, num_cars)) for name in ("race_time", "fuel", "tire", "progress", "speed")}
        trace0["pit_served"] = jnp.zeros((chunks, num_cars), bool)
        pose = lambda st: {"car": st.car, "res": st.res, "race": st.race}  # noqa: E731
        snap0 = None
        if snapshots:
            buffers = jax.tree_util.tree_map(lambda x: jnp.zeros((snapshots,) + x.shape, x.dtype), pose(state))
            snap0 = {"states": buffers, "count": jnp.zeros((), jnp.int32)}

        def decide(c, _):
            state, obs, carry, box, done, log, stops_at_line, served_any, n, snap, ref, wall, svc = c
            fuel_before = state.res.fuel
            action, carry = act(state, obs, carry, box.astype(jnp.float32), svc)
            obs2, state2, _, done2, info = stepper.step(jax.random.PRNGKey(0), state, action, params)
            # a finished race stays finished
            state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state, state2)
            obs = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), obs, obs2)
            live = ~done
            race = state.race
            k = race.laps_done - 1  # index of the lap just completed
            at_k = jnp.arange(laps)[None, :] == k[:, None]
            lap_now = (info["lap_completed"] & live)[:, None] & at_k
            pitted = race.pit_stops > stops_at_line
            log = dict(
                lap_time=jnp.where(lap_now, race.last_lap_time[:, None], log["lap_time"]),
                fuel=jnp.where(lap_now, state.res.fuel[:, None], log["fuel"]),
                tire=jnp.where(lap_now, state.res.tire[:, None], log["tire"]),
                compound=jnp.where(lap_now, state.res.compound[:, None], log["compound"]),
                pitted=jnp.where(lap_now, pitted[:, None], log["pitted"]),
                called=log["called"],
                # the fuel a stop put in, on the lap it was served in (before that lap's line)
                added=log["added"] + jnp.where(
                    (info["pit_served"] & live)[:, None]
                    & (jnp.arange(laps)[None, :] == jnp.clip(race.laps_done, 0, laps - 1)[:, None]),
                    jnp.maximum(state.res.fuel - fuel_before, 0.0)[:, None], 0.0),
            )
            stops_at_line = jnp.where(info["lap_completed"] & live, race.pit_stops, stops_at_line)
            # the strategist: asked at each pass of the decision point, its call goes out with the next action
            asked = info["decision_point"] & live
            if stint is None:
                pit_obs, held = green_rates(strategist_obs(state, laps, ref[:3]), ref[3], race, asked)
                ref = ref[:3] + (held,)
                call = asked & box_decision(strategy, pit_obs, race.laps_done, pit_net, pit_params, pit_obs_dim)
            else:
                wall = pit_wall.update(wall, state, info, live)
                stint_obs, lattice = pit_wall.view(state, wall, stint)
                wants, compound, fill = pit_wall.service(
                    jax.vmap(stint_policy, in_axes=(None, 0, 0))(pit_params, stint_obs, lattice), stint, wall)
                call = asked & wants
                svc = (jnp.where(call, compound, svc[0]), jnp.where(call, fill, svc[1]))
            # the next lap's rates are measured from here, or from the box after a stop (full again)
            moved = asked | (info["pit_served"] & live)
            ref = tuple(jnp.where(moved, now, old) for now, old in
                        zip((state.res.fuel, state.res.tire, race.progress), ref)) + ref[3:]
            at_lap = jnp.arange(laps)[None, :] == jnp.clip(race.laps_done, 0, laps - 1)[:, None]
            log["called"] = log["called"] | (call[:, None] & at_lap)
            served_any = served_any | (info["pit_served"] & live)
            n = n + live.astype(jnp.int32)
            if snapshots:
                keep = live & (race.laps_done[0] == snapshot_lap)
                index = jnp.where(keep, snap["count"], snapshots)  # out of range: dropped
                states = jax.tree_util.tree_map(lambda buf, x: buf.at[index].set(x, mode="drop"), snap["states"],
                                                pose(state))
                snap = {"states": states, "count": jnp.minimum(snap["count"] + keep, snapshots)}
            return (state, obs, carry, call, done | jnp.all(done2), log, stops_at_line, served_any, n, snap, ref, wall,
                    svc), None

        def chunk(c):
            i, inner, trace = c
            inner = inner[:7] + (jnp.zeros((num_cars,), bool),) + inner[8:]
            inner, _ = jax.lax.scan(decide, inner, None, trace_every)
            state, served = inner[0], inner[7]
            row = dict(race_time=state.race.race_time, fuel=state.res.fuel, tire=state.res.tire,
                       progress=state.race.progress, speed=state.car.speed, pit_served=served)
            trace = {name: trace[name].at[i].set(row[name]) for name in trace}
            return i + 1, inner, trace

        def running(c):
            # a field whose leader is not round within its laps' share of the allowance is out of time: a car
            # that crawls is cut off after its first lap's share, not after the whole race's
            i, inner, _ = c
            in_time = inner[8] < (jnp.max(inner[0].race.laps_done) + 1) * lap_allowance
            return (i < chunks) & ~inner[4] & in_time

        obs = env.observe(state, params)
        inner = (state, obs, carry0, jnp.zeros((num_cars,), bool), jnp.zeros((), bool), log0,
                 jnp.zeros((num_cars,), jnp.int32), jnp.zeros((num_cars,), bool), jnp.zeros((), jnp.int32), snap0,
                 (state.res.fuel, state.res.tire, state.race.progress, jnp.zeros((num_cars, 3))), wall0, svc0)
        i, inner, trace = jax.lax.while_loop(running, chunk, (jnp.zeros((), jnp.int32), inner, trace0))
        state, log, n, snap = inner[0], inner[5], inner[8], inner[9]
        race = state.race
        trace["chunks"] = i
        return RaceLog(
            lap_time=log["lap_time"], fuel_at_line=log["fuel"], tire_at_line=log["tire"], compound=log["compound"],
            fuel_added=log["added"], pitted=log["pitted"],
            box_called=log["called"], laps_done=race.laps_done, race_time=race.race_time,
            pit_time=race.pit_time_total, stops=race.pit_stops, finished=race.finished, crashed=race.crashed,
            stalled=race.stalled, position=positions(race), progress=race.progress, decisions=jnp.max(n),
            sc_start=race.sc_start, sc_end=race.sc_end, sc_violation_s=race.sc_violation_s,
            trace=trace, snapshots=snap,
        )

    return race
