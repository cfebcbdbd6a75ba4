"""Tyre compounds and the stop's service in the full env: grip and wear in the physics, the fuel a stop adds
and what it costs, the grid's set and load; a race that never changes compound is the race it always was."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.sim import expert, resources
from jaxrace.sim.env import EnvConfig, EnvParams, RaceEnv, validate_params

ENV = RaceEnv(EnvConfig())
PARAMS = ENV.default_params()
KEY = jax.random.PRNGKey(0)
SOFT, MEDIUM, HARD = (resources.compound_index(c) for c in resources.COMPOUNDS)


def with_resources(params, **fields):
    return params.replace(resources=dataclasses.replace(params.resources, **fields))


STEPS = 2600  # one length for every run here: a single compile per action width


@functools.partial(jax.jit, static_argnames=("explicit",))
def _drive(params, box_from, service, explicit):
    _, state = ENV.reset(KEY, params)
    profile = expert.speed_profile(state.track, params)

    def body(state, t):
        box = jnp.where((box_from >= 0) & (t >= box_from), 1.0, 0.0)
        action = expert.expert_action(state, params, profile, box=box)
        if explicit:
            action = jnp.concatenate([action, jnp.broadcast_to(service, (1, 2))], -1)
        _, state, _, _, info = ENV.step(KEY, state, action, params)
        return state, info

    return jax.lax.scan(body, state, jnp.arange(STEPS))


def drive_expert(params, steps, box_from=-1, service=None):
    """The scripted expert from the grid for `steps` (<= STEPS); a stop asked for from step `box_from` with
    `service` = (compound, fuel_to) as the action's extra columns (None: a 4-column action)."""
    final, info = _drive(params, jnp.asarray(box_from), jnp.asarray((0.0, 0.0) if service is None else service,
                                                                     jnp.float32), service is not None)
    return final, jax.tree_util.tree_map(lambda x: x[:steps], info)


def test_fresh_grip_and_cliff_follow_the_compound():
    p = PARAMS.resources
    fresh = [float(resources.grip_factor(1.0, p, c)) for c in (SOFT, MEDIUM, HARD)]
    assert fresh[0] > fresh[1] > fresh[2]
    np.testing.assert_allclose(fresh[1], float(resources.grip_factor(1.0, p)))  # medium: the earlier set
    # at a level between the soft's cliff and the hard's, the soft has fallen off and the hard has not
    level = p.cliff_at
    soft, hard = (float(resources.grip_factor(level, p, c)) / f for c, f in ((SOFT, fresh[0]), (HARD, fresh[2])))
    assert soft < hard - 0.15


@jax.jit
def _brake(params):
    _, state = ENV.reset(KEY, params)
    state = state.replace(car=state.car.replace(speed=jnp.full(1, 40.0)))

    def body(state, _):
        _, new, _, _, _ = ENV.step(KEY, state, jnp.array([[0.0, 0.0, 1.0, 0.0]]), params)
        return new, jnp.hypot(new.car.x - state.car.x, new.car.y - state.car.y)[0]

    final, moved = jax.lax.scan(body, state, None, 250)
    return final.car.speed[0], moved.sum()


def _braking_distance(compound):
    """Metres from 40 m/s to a stop, braking hard on a straight line (the friction circle's limit)."""
    speed, distance = _brake(with_resources(PARAMS, start_compound=compound))
    assert float(speed) < 0.1
    return float(distance)


def test_compounds_change_the_grip_in_the_friction_model():
    soft, medium, hard = (_braking_distance(c) for c in (SOFT, MEDIUM, HARD))
    assert soft < medium < hard
    assert hard / soft > 1.04  # the grip ratio 1.04 / 0.97, less what drag does at any grip


def test_compounds_change_the_wear():
    worn = {}
    for c in (SOFT, MEDIUM, HARD):
        _, info = drive_expert(with_resources(PARAMS, start_compound=c), 1500)
        worn[c] = 1.0 - float(info["tire"][-1, 0])
        assert int(info["compound"][-1, 0]) == c
    assert worn[SOFT] > 1.5 * worn[MEDIUM] > 2.25 * worn[HARD] > 0


def test_a_four_column_action_is_the_medium_full_service():
    # today's actions ask for the same set and a full tank: identical to asking for it explicitly
    _, plain = drive_expert(PARAMS, 2600, box_from=100)
    _, explicit = drive_expert(PARAMS, 2600, box_from=100, service=(MEDIUM, 1.0))
    for name in ("race_time", "fuel", "tire", "speed", "progress"):
        np.testing.assert_array_equal(np.asarray(plain[name]), np.asarray(explicit[name]))
    assert int(np.asarray(plain["pit_stops"])[-1, 0]) == 1


def test_a_stop_fits_the_compound_asked_for_and_fills_to_the_level():
    _, info = drive_expert(with_resources(PARAMS, start_fuel=0.3), 2600, box_from=100, service=(SOFT, 0.8))
    info = jax.tree_util.tree_map(np.asarray, info)
    k = int(np.argmax(info["pit_served"][:, 0]))
    assert info["compound"][k - 1, 0] == MEDIUM and info["compound"][k, 0] == SOFT
    assert info["fuel"][0, 0] < 0.3 and info["fuel"][k, 0] == pytest.approx(0.8)
    assert info["tire"][k, 0] == 1.0


def test_a_stop_costs_the_lane_plus_refuelling_per_tank_plus_the_tyre_change():
    race = dataclasses.replace(PARAMS.race, refuel_time=40.0, tyre_change_time=4.0)
    params = with_resources(PARAMS.replace(race=race), start_fuel=0.3)
    times = {}
    for fuel_to in (0.5, 1.0):
        _, info = drive_expert(params, 2600, box_from=100, service=(MEDIUM, fuel_to))
        info = jax.tree_util.tree_map(np.asarray, info)
        k = int(np.argmax(info["pit_served"][:, 0]))
        added = fuel_to - info["fuel"][k - 1, 0]
        np.testing.assert_allclose(info["stop_time"][k, 0], race.pit_time + 40.0 * added + 4.0, atol=1e-3)
        times[fuel_to] = info["stop_time"][k, 0]
    assert times[1.0] - times[0.5] == pytest.approx(40.0 * 0.5, abs=0.05)  # grows with the fuel added


def test_the_grid_load_is_mass():
    light, heavy = (drive_expert(with_resources(PARAMS, start_fuel=f), 500)[1] for f in (0.2, 1.0))
    assert float(light["progress"][-1, 0]) > float(heavy["progress"][-1, 0])


@pytest.mark.parametrize("field,value", [("start_fuel", 0.0), ("start_fuel", 1.5), ("start_compound", 3),
                                         ("compound_grip", (1.0, 0.0, 1.0)), ("compound_wear", (1.0, -1.0, 1.0)),
                                         ("compound_cliff_shift", (0.9, 0.0, 0.0))])
def test_bad_compound_params_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        validate_params(with_resources(EnvParams(), **{field: value}))


def test_unknown_compound_name_raises():
    with pytest.raises(ValueError, match="unknown tyre compound 'wet'"):
        resources.compound_index("wet")


def test_load_sensitivity_makes_a_full_tank_slower_at_the_limit():
    from jaxrace.sim import reference

    track = jax.jit(ENV.reset)(KEY, PARAMS)[1].track
    alpha = jnp.zeros(track.num_points)

    def lap(params, fuel):
        grip = reference.limit_grip(track, params, 1.0, fuel=fuel)
        return float(reference.line_lap_time(track, alpha, params, grip, fuel))

    loaded = with_resources(PARAMS, load_sensitivity=1.0)
    assert lap(PARAMS, 1.0) / lap(PARAMS, 0.0) < 1.01  # no sensitivity: grip-limited corners ignore the mass
    assert lap(loaded, 1.0) / lap(loaded, 0.0) > 1.03
    np.testing.assert_allclose(lap(loaded, 0.0), lap(PARAMS, 0.0), rtol=1e-6)  # an empty car: no change
    # the env applies the same factor: a loaded car brakes later than the same car empty
    grip = lambda params, fuel: float(resources.car_effects(
        resources.init_resources(KEY, 1, params.resources, fuel=fuel), "physical", params.car.mass,
        params.resources)[0][0])
    np.testing.assert_allclose(grip(loaded, 1.0), PARAMS.car.mass / (PARAMS.car.mass + PARAMS.resources.fuel_mass),
                               rtol=1e-6)
    assert grip(PARAMS, 1.0) == 1.0


def test_a_lap_sized_tank_scales_burn_and_wear_by_the_track_length():
    """RaceParams.lap_sized_m: sized to the track's own length the race is the metre-sized one; sized to
    half of it, the car burns and wears half as much (the stint race's tank holds the same laps everywhere)."""
    _, state = ENV.reset(KEY, PARAMS)
    length = float(state.track.length)
    steps = 1500
    plain, _ = drive_expert(PARAMS, steps)
    same, _ = drive_expert(PARAMS.replace(race=PARAMS.race.replace(lap_sized_m=length)), steps)
    half, _ = drive_expert(PARAMS.replace(race=PARAMS.race.replace(lap_sized_m=0.5 * length)), steps)
    np.testing.assert_allclose(np.asarray(same.res.fuel), np.asarray(plain.res.fuel), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(same.car.x), np.asarray(plain.car.x), rtol=1e-5)
    for field in ("fuel", "tire"):
        used, halved = 1.0 - float(getattr(plain.res, field)[0]), 1.0 - float(getattr(half.res, field)[0])
        assert used > 0.05
        np.testing.assert_allclose(halved, 0.5 * used, rtol=0.03)
    with pytest.raises(ValueError, match="lap_sized_m"):
        validate_params(PARAMS.replace(race=PARAMS.race.replace(lap_sized_m=-1.0)))
