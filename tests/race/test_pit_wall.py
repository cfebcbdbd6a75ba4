"""A stint strategist on track (sim.pit_wall through race.full_race): the grid's set and load, a stop's
compound and fill, the pit wall's half-laps and the safety car, on the scripted expert (no frames: cheap)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.race import evaluate, full_race
from jaxrace.race.full_race import PitStrategy
from jaxrace.sim import pit_wall, stints
from jaxrace.sim import stint_references as R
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
    race = full_race.make_race(ENV, ("expert",), laps=LAPS, repeat=2, max_decisions=8000, trace_every=5,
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
    # "fill 1" is a full model tank, tank_laps green laps of this track's fuel as the wall measured it on lap 1
    filled = min(1.0, STINT.tank_laps * (0.5 - log.fuel_at_line[0, 0]) * (1 + pit_wall.FUEL_MARGIN))
    assert filled - 0.03 < log.fuel_at_line[0, 1] <= filled  # filled in the pit, before the line
    assert log.tire_at_line[0, 1] > 0.97
    # the stop put in what the tank lacked (more than at lap 1's line, by under a lap's use), on its lap only
    added, after_lap_1 = log.fuel_added[0], log.fuel_at_line[0, 0]
    assert filled - after_lap_1 < added[1] < filled - after_lap_1 + 0.25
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


def test_the_wall_counts_fuel_in_green_laps_of_the_track():
    """A track (or a driver) that burns more than the model's lap reads as less fuel on the lattice, and a fill
    of k half-laps puts in k / 2 of the track's laps (capped at a full tank)."""
    _, state = ENV.reset(jax.random.PRNGKey(0), PARAMS)
    state = state.replace(res=state.res.replace(fuel=jnp.full((1,), 0.5)))
    wall = pit_wall.start(state.res, STINT)
    assert float(wall.lap_fuel[0]) == pytest.approx(1.0 / STINT.tank_laps)  # the model's until a lap is driven
    _, nominal = pit_wall.view(state, wall, STINT)
    hungry_wall = wall.replace(burnt=jnp.full((1,), 0.5 / (1 + pit_wall.FUEL_MARGIN)), measured=jnp.full((1,), 2))
    _, hungry = pit_wall.view(state, hungry_wall, STINT)  # two laps measured at 0.25 (with the margin)
    need = 2  # a green lap's quanta, added back: the lattice holds the fuel at the lap's start
    assert int(nominal.fuel[0]) == 8 + need and int(hungry.fuel[0]) == 4 + need  # 4 laps of 0.125, 2 of 0.25
    fills = jnp.asarray([0, stints.box_action("medium", 0.5, STINT),
                         stints.box_action("medium", 1.0, STINT)])

    def burning(per_lap):
        burnt = jnp.full((3,), per_lap / (1 + pit_wall.FUEL_MARGIN))
        return wall.replace(burnt=burnt, measured=jnp.ones((3,), jnp.int32))

    box, _, level = pit_wall.service(fills, STINT, burning(0.1))
    assert box.tolist() == [False, True, True]
    np.testing.assert_allclose(np.asarray(level[1:]), [0.4, 0.8], rtol=1e-6)  # 4 and 8 laps of 0.1
    _, _, capped = pit_wall.service(fills, STINT, burning(0.2))
    assert float(capped[2]) == 1.0

