"""jaxrace.make: gymnax 1.x's contract on every registered id, its overrides and errors, gymnax's own wrappers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrace
from jaxrace.errors import ConfigError

IDS = ["Race-v0", "RaceFeatures-v0", "Stint-v0", "Strategy-v0"]
SMALL = {"Race-v0": {"pool_size": 2}, "RaceFeatures-v0": {"pool_size": 4}}  # small pools: quick to build


@pytest.fixture(scope="module")
def envs():
    return {env_id: jaxrace.make(env_id, **SMALL.get(env_id, {})) for env_id in IDS}


def test_registered_envs_lists_the_four_ids():
    assert set(IDS) <= set(jaxrace.registered_envs())


@pytest.mark.parametrize("env_id", IDS)
def test_the_gymnax_contract(envs, env_id):
    env, params = envs[env_id]
    assert env.name == env_id
    assert env.default_params is env.default_params  # a property, built once by make
    obs_space, act_space = env.observation_space(params), env.action_space(params)
    key = jax.random.PRNGKey(0)
    obs, state = env.reset(key, params)
    assert obs.shape == tuple(obs_space.shape) and obs.dtype == jnp.dtype(obs_space.dtype)
    assert bool(obs_space.contains(obs))
    obs_none, _ = env.reset(key)  # params=None: the defaults
    np.testing.assert_array_equal(obs_none, obs)
    action = act_space.sample(jax.random.PRNGKey(1))
    assert bool(act_space.contains(action))
    out = env.step(jax.random.PRNGKey(2), state, action, params)
    assert len(out) == 6
    obs2, _, reward, terminated, truncated, info = out
    assert obs2.shape == obs.shape and obs2.dtype == obs.dtype
    assert reward.shape == () and jnp.issubdtype(reward.dtype, jnp.floating)
    assert terminated.shape == () and terminated.dtype == bool and truncated.dtype == bool
    assert {"terminated", "truncated", "final_observation"} <= set(info)
    np.testing.assert_array_equal(info["final_observation"], obs2)  # no episode ended: the same observation
    if env_id in ("Stint-v0", "Strategy-v0"):
        assert env.num_actions == act_space.n
    else:
        assert env.num_actions == 4 and act_space.shape == (4,)


def test_step_resets_inside_and_keeps_the_final_observation(envs):
    env, params = envs["Strategy-v0"]
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    fresh, _ = env.reset(jax.random.PRNGKey(5), params)
    for lap in range(env.config.race_laps):  # never pit: the race ends at the flag (or runs dry)
        obs, state, _, terminated, truncated, info = env.step(jax.random.PRNGKey(lap), state, 0, params)
        if terminated:
            break
    assert bool(terminated) and not bool(truncated)
    np.testing.assert_array_equal(obs, fresh)  # the next race's first observation (the table's race is fixed)
    assert not np.array_equal(info["final_observation"], obs)  # the ended race's last one


def test_a_car_env_truncates_at_its_step_limit():
    env, params = jaxrace.make("RaceFeatures-v0", pool_size=2, max_steps=8, action_repeat=4)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    flags = []
    for t in range(3):
        _, state, _, terminated, truncated, _ = env.step(jax.random.PRNGKey(t), state, jnp.array([0, 0.5, 0, 0]))
        flags.append((bool(terminated), bool(truncated)))
    assert flags == [(False, False), (False, True), (False, False)]  # 8 physics steps = 2 decisions, then a reset


def test_overrides_reach_the_config_and_the_params():
    env, params = jaxrace.make("RaceFeatures-v0", pool_size=3, pool_seed=7, num_laps=5, mu=1.3, half_width=8.0,
                               action_repeat=2)
    assert params.tracks.length.shape == (3,)
    assert float(params.race.num_laps) == 5 and float(params.car.mu) == 1.3
    assert env.config.track.half_width == 8.0 and env.action_repeat == 2
    _, fresh = jaxrace.make("RaceFeatures-v0", pool_size=0)
    assert fresh.tracks is None  # no pool: every reset generates its own track
    stint, stint_params = jaxrace.make("Stint-v0", race_laps=12, sc_rate=0.2)
    assert stint.config.race_laps == 12 and float(stint_params.sc_rate) == pytest.approx(0.2)
    strat, _ = jaxrace.make("Strategy-v0", race_laps=6, table="synthetic")
    assert strat.config.race_laps == 6


@pytest.mark.parametrize("env_id, overrides, named", [
    ("RaceFeatures-v0", {"num_lap": 3}, "num_laps"),  # a typo: the error names the setting it may mean
    ("RaceFeatures-v0", {"mu": -1.0}, "mu"),
    ("RaceFeatures-v0", {"pool_size": -1}, "pool_size"),
    ("RaceFeatures-v0", {"frame_size": -2}, "frame_size"),
    ("RaceFeatures-v0", {"num_cars": 2}, "num_cars"),
    ("Stint-v0", {"race_laps": 1}, "race_laps"),
    ("Stint-v0", {"sc_rate": 2.0}, "sc_rate"),
    ("Strategy-v0", {"table": "mine"}, "table"),
    ("Racee-v0", {}, "Race-v0"),
])
def test_a_bad_setting_is_an_error_that_names_it(env_id, overrides, named):
    with pytest.raises(ConfigError, match=named):
        jaxrace.make(env_id, **overrides)


def test_gymnax_makes_the_ids_and_its_wrappers_run_them(envs):
    gymnax = pytest.importorskip("gymnax")
    from gymnax.wrappers.compat import LegacyStepAPIWrapper
    from gymnax.wrappers.purerl import FlattenObservationWrapper, LogWrapper

    assert {f"jaxrace/{i}" for i in IDS} <= set(gymnax.registered_envs)
    env, params = gymnax.make("jaxrace/Stint-v0")
    assert env.name == "Stint-v0" and params is env.default_params
    for env_id in IDS:
        base, _ = envs[env_id]
        env = LogWrapper(FlattenObservationWrapper(base))
        assert env.observation_space(base.default_params).shape == (int(np.prod(base.observation_space().shape)),)
        keys = jax.random.split(jax.random.PRNGKey(0), 3)
        obs, state = jax.vmap(env.reset)(keys)  # params=None, as PureJaxRL-style trainers call it

        def step(carry, key, env=env, base=base):
            state, _ = carry
            actions = jax.vmap(base.action_space().sample)(jax.random.split(key, 3))
            obs, state, reward, terminated, truncated, info = jax.vmap(env.step)(jax.random.split(key, 3), state,
                                                                                  actions)
            return (state, obs), (reward, info["returned_episode"])

        (state, obs), (rewards, ended) = jax.lax.scan(step, (state, obs), jax.random.split(jax.random.PRNGKey(1), 4))
        assert obs.ndim == 2 and rewards.shape == (4, 3) and ended.shape == (4, 3)
        legacy = LegacyStepAPIWrapper(base)
        o, s = legacy.reset(jax.random.PRNGKey(0))
        assert len(legacy.step(jax.random.PRNGKey(1), s, base.action_space().sample(jax.random.PRNGKey(2)))) == 5
