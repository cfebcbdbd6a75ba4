"""The default physical constants give a real strategy problem (figures measured in the full env)."""

import functools

import jax
import numpy as np
import pytest

from jaxrace.sim import calibrate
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
            lap = functools.partial(calibrate.flying_lap, ENV, PARAMS, track)
            return {
                "fresh": lap(0.5, 1.0),
                "worn": lap(0.5, 0.3),
                "cliff": lap(0.5, 0.1),
                "full": lap(1.0, 1.0),
                "light": lap(0.35, 1.0),  # enough for the run-up and the lap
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
