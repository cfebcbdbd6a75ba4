"""The default physical constants give a real strategy problem (figures measured in the full env, the way lap
tables measure them: lap 2 of a race from the grid), and the measured lap is a race's lap."""

import functools

import jax
import numpy as np
import pytest

from jaxrace.race import evaluate
from jaxrace.sim import expert, lap_timing
from jaxrace.sim import track as tracks
from jaxrace.sim.env import EnvConfig, RaceEnv

ENV = RaceEnv(EnvConfig())
PARAMS = ENV.default_params()


@pytest.fixture(scope="module")
def laps():
    pool = tracks.generate_pool(jax.random.PRNGKey(42), 3, ENV.config.track)

    @jax.jit
    def measure(pool):
        def one(track):
            lap = functools.partial(lap_timing.out_lap_then_flying_lap, ENV, PARAMS, track)
            return {
                "fresh": lap(0.5, 1.0),
                "worn": lap(0.5, 0.3),
                "cliff": lap(0.5, 0.1),
                "full": lap(1.0, 1.0),
                "light": lap(0.35, 1.0),
                "stop": lap(1.0, 1.0, box=True),
            }

        return jax.vmap(one)(pool)

    return jax.tree_util.tree_map(np.asarray, measure(pool))


def test_a_ten_lap_race_needs_at_least_one_stop(laps):
    # fuel per flying lap on a full tank: ten of them do not fit in one tank on any of the tracks
    assert np.all(laps["full"]["completed"])
    assert np.all(10 * laps["full"]["fuel_used"] > 1.05)


def test_worn_tires_are_measurably_slower(laps):
    fresh, worn, cliff = laps["fresh"]["lap_time"], laps["worn"]["lap_time"], laps["cliff"]["lap_time"]
    assert np.all(worn > fresh * 1.01)  # the gentle fade
    assert np.all(cliff > worn * 1.03)  # and the cliff


def test_fuel_is_mass(laps):
    assert np.all(laps["light"]["lap_time"] < laps["full"]["lap_time"])


def test_a_stop_costs_the_pit_time_plus_the_lane(laps):
    extra = laps["stop"]["lap_time"] - laps["full"]["lap_time"]
    assert np.all(extra > PARAMS.race.pit_time) and np.all(extra < PARAMS.race.pit_time + 8.0)


def test_the_measured_lap_is_the_race_s_second_lap():
    # the table's lap (levels set again at the line) against lap 2 of a plain race on the same tracks
    pool = tracks.generate_pool(jax.random.PRNGKey(42), 3, ENV.config.track)

    @jax.jit
    def both(track):
        measured = lap_timing.out_lap_then_flying_lap(ENV, PARAMS, track, 1.0, 1.0)
        act, carry = lap_timing.expert_policy(PARAMS, expert.speed_profile(track, PARAMS))
        _, lap_times, _ = evaluate.drive(ENV, act, carry, PARAMS, track, laps=3, repeat=1, decisions=6000)
        return measured["lap_time"], lap_times[1]

    measured, raced = jax.vmap(both)(pool)
    np.testing.assert_allclose(np.asarray(measured), np.asarray(raced), rtol=0.02)


def test_a_lap_table_starts_where_a_run_up_fails():
    # with the racing preset's speed-sensitive steering, a run-up launched just before a hairpin puts the expert
    # off the road on this pool track; lap 2 from the grid completes there, as it does in a race
    env = RaceEnv(EnvConfig(steer_grip=1.5))
    params = env.default_params()
    pool = tracks.generate_pool(jax.random.PRNGKey(1000), 8, env.config.track)
    track = jax.tree_util.tree_map(lambda x: x[4], pool)
    run_up = jax.jit(lambda t: lap_timing.flying_lap(env, params, t, 1.0, 1.0))(track)
    grid = jax.jit(lambda t: lap_timing.out_lap_then_flying_lap(env, params, t, 1.0, 1.0))(track)
    assert not bool(run_up["completed"])
    assert bool(grid["completed"]) and np.isfinite(float(grid["lap_time"]))


def test_a_race_stopped_when_it_is_over_is_the_race_run_for_the_whole_allowance(monkeypatch):
    # drive runs chunks until every race of the batch is over; without chunks (DRIVE_CHUNK None) it runs every
    # decision of the allowance in one scan: both give the same laps, path and final state, also for a race the
    # allowance cuts off (the second: too few decisions for its 2 laps)
    pool = tracks.generate_pool(jax.random.PRNGKey(42), 2, ENV.config.track)

    def race(decisions):
        def one(track):
            act, carry = lap_timing.expert_policy(PARAMS, expert.speed_profile(track, PARAMS))
            state, lap_times, path = evaluate.drive(ENV, act, carry, PARAMS, track, laps=2, repeat=1,
                                                    decisions=decisions)
            return state.race.progress, state.race.race_time, lap_times, path

        return jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(one))(pool))

    chunked, cut = race(8000), race(1500)
    monkeypatch.setattr(evaluate, "DRIVE_CHUNK", None)
    whole, whole_cut = race(8000), race(1500)
    assert np.all(chunked[2] > 0) and np.all(cut[2][:, 1] == 0)  # every race finished / was cut off
    assert np.isnan(chunked[3][:, -1]).all()  # the path is NaN once the race is over
    for a, b in zip(chunked + cut, whole + whole_cut):
        np.testing.assert_array_equal(a, b)
