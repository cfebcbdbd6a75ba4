"""A stint strategist on track (race.pit_wall through race.hierarchy): the grid's set and load, a stop's
compound and fill, the pit wall's half-laps and the safety car, on the scripted expert (no frames: cheap)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.race import evaluate, hierarchy
from jaxrace.race.hierarchy import PitStrategy
from jaxrace.sim import stint_references as R
from jaxrace.sim import stints
from jaxrace.sim.env import EnvConfig, RaceEnv
from jaxrace.sim.resources import COMPOUNDS
from jaxrace.sim.track import TrackConfig

LAPS = 4
ENV = RaceEnv(EnvConfig(num_cars=1))
PARAMS = ENV.default_params()
TRACK = evaluate.held_out_track(1001, TrackConfig())
STINT = stints.StintConfig(race_laps=LAPS, tank_laps=8)
SOFT, MEDIUM, HARD = range(3)


def plan_race(plan, sc_rate=0.0, sc_window=0):
    policy = lambda plan, obs, state: R.plan_policy(plan, STINT, sc_window)(obs, state)  # noqa: E731
    race = hierarchy.make_race(ENV, ("expert",), laps=LAPS, repeat=2, max_decisions=8000, trace_every=5,
                               stint=STINT, stint_policy=policy)
    params = PARAMS.replace(race=dataclasses.replace(PARAMS.race, sc_rate=sc_rate))
    never = jax.tree_util.tree_map(lambda x: x[None], PitStrategy.never(LAPS))
    run = jax.jit(lambda plan: race(TRACK, params, never, pit_params=plan, sc_key=jax.random.PRNGKey(3)))
    return jax.tree_util.tree_map(np.asarray, run(plan))


def two_stint_plan():
    """Softs with half a tank, then box at the end of lap 2 (0-based 1) for hards and a full tank."""
    stops = np.full((R.MAX_STOPS,), LAPS, np.int32)
    stops[0] = 1
    compounds = np.full((R.MAX_STOPS + 1,), HARD, np.int32)
    compounds[0] = SOFT
    fills = np.full((R.MAX_STOPS + 1,), 4, np.int32)  # fuel_options[4] = 1.0
    fills[0] = 0  # 0.5
    return R.Plan(jnp.asarray(stops), jnp.asarray(compounds), jnp.asarray(fills))


def test_the_plan_sets_the_grid_and_the_stop_serves_its_compound_and_fill():
    log = plan_race(two_stint_plan())
    assert log.finished[0] and log.laps_done[0] == LAPS and log.stops[0] == 1
    assert log.pitted[0].tolist() == [False, True, False, False]
    assert [COMPOUNDS[c] for c in log.compound[0]] == ["soft", "hard", "hard", "hard"]
    assert 0.3 < log.fuel_at_line[0, 0] < 0.5  # started on half a tank
    assert log.fuel_at_line[0, 1] > 0.97  # filled to full in the pit, before the line
    assert log.tire_at_line[0, 1] > 0.97
    # the stop put in what the tank lacked (more than at lap 1's line, by under a lap's use), on its lap only
    added, after_lap_1 = log.fuel_added[0], log.fuel_at_line[0, 0]
    assert 1.0 - after_lap_1 < added[1] < 1.0 - after_lap_1 + 0.25
    assert added[[0, 2, 3]].sum() == 0.0


def test_under_a_safety_car_the_plan_s_window_brings_the_stop_forward():
    # rate 1: the safety car is out from lap 1 (0-based); a plan stopping on lap 2 with a 2-lap window boxes on
    # lap 1 under it, and the stop costs the safety car's share
    plan = two_stint_plan()
    plan = R.Plan(plan.stop_laps.at[0].set(2), plan.compounds, plan.fills)
    green = plan_race(plan, sc_rate=0.0)
    early = plan_race(plan, sc_rate=1.0, sc_window=2)
    assert green.pitted[0].tolist() == [False, False, True, False]
    assert int(early.sc_start[0]) == 1 and early.pitted[0].tolist() == [False, True, False, False]
    assert early.finished[0] and early.stops[0] == 1  # no stop brought forward that the plan does not have
    assert early.pit_time[0] == pytest.approx(float(PARAMS.race.pit_time * PARAMS.race.sc_stop_share), rel=1e-4)
