"""The full env's safety car: a seeded draw per race that no policy changes, the delta speed and its violations,
the cheaper stop under it, the HUD flag; with the default rate 0 there is never one."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.sim import expert, render
from jaxrace.sim.env import EnvConfig, EnvParams, RaceEnv, validate_params
from jaxrace.sim.race import NO_SAFETY_CAR, draw_safety_car

ENV = RaceEnv(EnvConfig())
PARAMS = ENV.default_params(num_laps=6)
KEY = jax.random.PRNGKey(0)


def with_race(params, **fields):
    return params.replace(race=dataclasses.replace(params.race, **fields))


def test_draws_are_seeded_and_follow_the_rate():
    keys = jax.random.split(KEY, 4000)
    params = with_race(PARAMS, sc_rate=0.2)
    start, end = jax.vmap(lambda k: draw_safety_car(k, params.race))(keys)
    again = jax.vmap(lambda k: draw_safety_car(k, params.race))(keys)
    np.testing.assert_array_equal(np.asarray(start), np.asarray(again[0]))
    start, end = np.asarray(start), np.asarray(end)
    out = start != NO_SAFETY_CAR
    # a chance of 0.2 at each of laps 1..4 of a 6-lap race
    assert abs(out.mean() - (1 - 0.8**4)) < 0.03
    assert np.all((start[out] >= 1) & (start[out] <= 4))
    assert np.all((end[out] - start[out] >= 2) & (end[out] - start[out] <= 3))
    none = jax.vmap(lambda k: draw_safety_car(k, PARAMS.race))(keys)[0]
    assert np.all(np.asarray(none) == NO_SAFETY_CAR)  # the default rate: never


def test_the_draw_leaves_every_other_random_number_alone():
    # paper mode draws its depletion rates from the reset key: a safety car must not move them
    env = RaceEnv(EnvConfig(resource_mode="paper"))
    params = env.default_params()
    plain = jax.jit(env.reset)(KEY, params)[1]
    with_sc = jax.jit(env.reset)(KEY, with_race(params, sc_rate=0.5))[1]
    np.testing.assert_array_equal(np.asarray(plain.res.fuel_rate), np.asarray(with_sc.res.fuel_rate))


@jax.jit
def _drive(params, state, box_from, delta_seen):
    profile = expert.speed_profile(state.track, params)
    seen = with_race(params, sc_delta_speed=delta_seen)  # the delta the expert drives to (a huge one: blind)

    def body(state, t):
        box = jnp.where((box_from >= 0) & (t >= box_from), 1.0, 0.0)
        action = expert.expert_action(state, seen, profile, box=box)
        _, state, _, _, info = ENV.step(KEY, state, action, params)
        return state, info

    return jax.lax.scan(body, state, jnp.arange(5000))


def drive_expert(params, state, box_from=-1, obey=True):
    """5,000 steps of the scripted expert (one compile for every run here)."""
    delta = params.race.sc_delta_speed if obey else 1e3
    return _drive(params, state, jnp.asarray(box_from), jnp.asarray(delta, jnp.float32))


def sc_state(params, start=1, end=3):
    """A reset whose safety car is out for laps [start, end)."""
    state = jax.jit(ENV.reset)(KEY, params)[1]
    full = lambda v: jnp.full_like(state.race.sc_start, v)
    return state.replace(race=state.race.replace(sc_start=full(start), sc_end=full(end)))


def test_the_expert_keeps_the_delta_and_a_blind_one_breaks_it():
    params = PARAMS
    obey = jax.tree_util.tree_map(np.asarray, drive_expert(params, sc_state(params))[1])
    blind = jax.tree_util.tree_map(np.asarray, drive_expert(params, sc_state(params), obey=False)[1])
    under = obey["safety_car"][:, 0]
    assert under.any() and not under[0]  # out from the line of lap 1, not on the grid
    assert obey["sc_violation_s"][-1, 0] == 0.0  # within the delta (after the room to slow down)
    assert blind["sc_violation_s"][-1, 0] > 10.0
    speed = obey["speed"][under, 0]
    assert np.median(speed) < params.race.sc_delta_speed


def test_a_stop_under_the_safety_car_costs_its_share():
    params = PARAMS
    state = sc_state(params, start=0, end=3)  # out from the start: the first stop is under it
    info = jax.tree_util.tree_map(np.asarray, drive_expert(params, state, box_from=100)[1])
    k = int(np.argmax(info["pit_served"][:, 0]))
    assert info["safety_car"][k, 0]
    np.testing.assert_allclose(info["stop_time"][k, 0], params.race.pit_time * params.race.sc_stop_share, atol=1e-4)


def test_the_hud_flags_the_safety_car():
    env = RaceEnv(EnvConfig(frame_size=64, texture_size=512))
    params = env.default_params()
    obs, state = jax.jit(env.reset)(KEY, params)
    green = np.asarray(obs.frame[0])
    full = lambda v: jnp.full_like(state.race.sc_start, v)
    flagged = np.asarray(jax.jit(env.render)(state.replace(race=state.race.replace(sc_start=full(0), sc_end=full(2))),
                                             params)[0])
    top = env.config.render_config.view_rows
    assert np.all(flagged[top] == render.PALETTE[render.SAFETY_CAR])
    assert not np.any(np.all(green == render.PALETTE[render.SAFETY_CAR], axis=-1))
    np.testing.assert_array_equal(flagged[top + 1:], green[top + 1:])


@pytest.mark.parametrize("field,value", [("sc_rate", -0.1), ("sc_rate", 1.5), ("sc_stop_share", 2.0),
                                         ("sc_delta_speed", 0.0), ("sc_min_laps", 0)])
def test_bad_safety_car_params_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        validate_params(with_race(EnvParams(), **{field: value}))


def test_the_reward_costs_each_m_s_above_the_delta_and_the_features_flag_it():
    params = with_race(PARAMS, sc_delta_speed=10.0)
    state = sc_state(params, start=0, end=3)
    # the car well into lap 0 (past the grace distance) at 25 m/s: 15 m/s over the delta
    race = state.race.replace(progress=state.race.progress + 400.0)
    state = state.replace(race=race, car=state.car.replace(speed=jnp.full_like(state.car.speed, 25.0)))
    green = state.replace(race=race.replace(sc_start=jnp.full_like(race.sc_start, NO_SAFETY_CAR),
                                            sc_end=jnp.full_like(race.sc_end, NO_SAFETY_CAR)))
    coast = jnp.zeros((ENV.num_cars, 4))
    step = jax.jit(ENV.step)
    obs_sc, after_sc, reward_sc, _, _ = step(KEY, state, coast, params)
    obs_green, _, reward_green, _, _ = step(KEY, green, coast, params)
    speed = float(after_sc.car.speed[0])
    expected = params.race.delta_cost * params.race.dt * (speed - 10.0)
    np.testing.assert_allclose(float(reward_green[0] - reward_sc[0]), expected, rtol=1e-3)
    flag = ENV.feature_names().index("safety_car")
    assert obs_sc.features[0, flag] == 1.0 and obs_green.features[0, flag] == 0.0


def test_training_episodes_get_a_safety_car_lap_at_the_share_asked():
    from jaxrace.sim.wrappers import SafetyCarLaps

    keys = jax.random.split(KEY, 400)
    pooled = ENV.with_track_pool(PARAMS, KEY, 2)  # resets gather a stored track: cheap
    draw = jax.jit(lambda share: jax.vmap(lambda k: SafetyCarLaps(ENV, share).reset(k, pooled)[1].race)(keys),
                   static_argnums=0)
    always = draw(1.0)
    start, end = np.asarray(always.sc_start[:, 0]), np.asarray(always.sc_end[:, 0])
    assert set(start.tolist()) == {0, 1} and np.all(end == start + 1)
    some = draw(0.25)
    share = float(np.mean(np.asarray(some.sc_start[:, 0]) != NO_SAFETY_CAR))
    assert abs(share - 0.25) < 0.07
    again = draw(0.25)
    np.testing.assert_array_equal(np.asarray(some.sc_start), np.asarray(again.sc_start))
    with pytest.raises(ValueError, match="share"):
        SafetyCarLaps(ENV, 1.5)
