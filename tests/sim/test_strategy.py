"""Lap-level strategy model: lap table, env semantics, exact DP, baselines."""

from __future__ import annotations

import dataclasses
import itertools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.sim import strategy as S
from jaxrace.sim.wrappers import AutoReset

CONFIG = S.StrategyConfig()
KEY = jax.random.PRNGKey(0)


def drive(state, action, table, config=CONFIG):
    """One lap of the strategy env: (obs, state, reward, done, info)."""
    return S.StrategyEnv(config).step(KEY, state, jnp.asarray(action), S.StrategyParams(table))


@pytest.fixture(scope="module")
def table():
    return S.synthetic_lap_table()


def linear_table(base=20.0, wear_cost=5.0, fuel_cost=1.0, fuel_use=0.3, tire_use=0.2, pit_time=1.0, pit_loss=0.5):
    """lap_time linear in (fuel, tire) and constant use: bilinear interpolation is exact on it."""
    grid = jnp.linspace(0.0, 1.0, 5)
    fuel, tire = jnp.meshgrid(grid, grid, indexing="ij")
    return S.LapTable(
        fuel_grid=grid, tire_grid=grid, lap_time=base + fuel_cost * fuel + wear_cost * (1 - tire),
        fuel_used=jnp.full_like(fuel, fuel_use), tire_used=jnp.full_like(fuel, tire_use),
        pit_loss=jnp.asarray(pit_loss), pit_time=jnp.asarray(pit_time),
    )


# ---------------------------------------------------------------------------------------- the lap table
def test_bilinear_is_exact_on_linear_tables_and_clamps_outside():
    table = linear_table()
    rng = np.random.default_rng(0)
    fuel, tire = rng.random(50), rng.random(50)
    lap_time, fuel_used, _ = jax.vmap(table.lookup)(jnp.asarray(fuel), jnp.asarray(tire))
    np.testing.assert_allclose(lap_time, 20 + fuel + 5 * (1 - tire), rtol=1e-5)
    np.testing.assert_allclose(fuel_used, 0.3, rtol=1e-6)
    inside, _, _ = table.lookup(jnp.asarray(1.0), jnp.asarray(0.0))
    outside, _, _ = table.lookup(jnp.asarray(1.7), jnp.asarray(-0.4))
    assert float(outside) == pytest.approx(float(inside))


def test_bilinear_hits_grid_nodes(table):
    i, j = 7, 13
    got = table.lookup(table.fuel_grid[i], table.tire_grid[j])
    for value, name in zip(got, ("lap_time", "fuel_used", "tire_used"), strict=True):
        assert float(value) == pytest.approx(float(getattr(table, name)[i, j]), rel=1e-6)


def test_synthetic_table_has_the_promised_shape(table):
    S.validate_lap_table(table)
    fresh, _, _ = table.lookup(jnp.asarray(1.0), jnp.asarray(1.0))
    assert 25.0 <= float(fresh) <= 30.0
    lighter, _, _ = table.lookup(jnp.asarray(0.3), jnp.asarray(1.0))
    plateau, _, _ = table.lookup(jnp.asarray(0.5), jnp.asarray(0.5))
    knee, _, _ = table.lookup(jnp.asarray(0.5), jnp.asarray(0.25))
    cliff, _, _ = table.lookup(jnp.asarray(0.5), jnp.asarray(0.05))
    assert float(lighter) < float(fresh)  # fuel mass costs time
    assert float(cliff) - float(knee) > 3 * (float(knee) - float(plateau))  # plateau, then a cliff
    never = S.rollout(S.never_pit_policy, table, CONFIG)
    laps_on_one_tank = int(np.sum((np.asarray(never.lap_seconds) > 0) & (np.asarray(never.lap_seconds) < 100)))
    assert bool(never.dnf) and laps_on_one_tank == 6  # dry on the 7th lap


def test_validate_lap_table_rejects_bad_tables(table):
    with pytest.raises(ValueError, match="shape"):
        S.validate_lap_table(table.replace(lap_time=table.lap_time[:-1]))
    with pytest.raises(ValueError, match="ascending"):
        S.validate_lap_table(table.replace(fuel_grid=table.fuel_grid[::-1]))
    with pytest.raises(ValueError, match="non-finite"):
        S.validate_lap_table(table.replace(tire_used=table.tire_used.at[0, 0].set(jnp.nan)))


# ------------------------------------------------------------------------------------------ env semantics
def test_box_serves_the_stop_before_the_line(table):
    state = S.start_state(fuel=0.6, tire=0.5)
    lap_time, _, _ = table.lookup(state.fuel, state.tire)
    _, nxt, _, done, info = drive(state, S.BOX, table)
    assert float(nxt.fuel) == 1.0 and float(nxt.tire) == 1.0 and int(nxt.stops) == 1
    assert float(info["lap_seconds"]) == pytest.approx(float(lap_time) + 15.0 + float(table.pit_loss))
    assert not bool(done) and not bool(info["terminated"]) and not bool(info["truncated"])


def test_running_dry_is_a_dnf_with_penalty(table):
    state = S.start_state(fuel=0.05, tire=0.9)
    _, nxt, reward, done, info = drive(state, S.BOX, table)
    assert bool(nxt.dnf) and bool(done) and bool(info["terminated"]) and int(nxt.stops) == 0
    assert float(nxt.race_time) == pytest.approx(CONFIG.dnf_penalty_s)
    assert float(reward) < -50


def test_race_ends_by_termination_after_the_last_lap(table):
    result = S.rollout(S.threshold_policy(0.2), table, CONFIG)
    assert not bool(result.dnf)
    assert float(result.t_total) == pytest.approx(float(np.sum(result.lap_seconds)), rel=1e-6)
    state = S.start_state(lap=CONFIG.race_laps - 1)
    _, _, _, done, info = drive(state, S.STAY_OUT, table)
    assert bool(done) and bool(info["terminated"]) and not bool(info["truncated"])


def test_auto_reset_starts_a_new_race(table):
    state = S.start_state(lap=CONFIG.race_laps - 1, fuel=0.5, tire=0.5)
    env = AutoReset(S.StrategyEnv(CONFIG))
    obs, nxt, _, done, info = env.step(KEY, state, jnp.asarray(S.STAY_OUT), S.StrategyParams(table))
    assert bool(done) and int(nxt.lap) == 0 and float(nxt.fuel) == 1.0 and float(nxt.race_time) == 0.0
    np.testing.assert_allclose(obs, S.observe(S.start_state(), table, CONFIG))
    # the ended race's last observation and clock come with it
    assert float(info["race_time"]) > 0
    np.testing.assert_allclose(info["final_obs"], S.observe(drive(state, S.STAY_OUT, table)[1], table, CONFIG))


def test_env_under_jit_and_vmap_stays_in_range(table):
    config = dataclasses.replace(CONFIG, random_starts=True)
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    env, params = AutoReset(S.StrategyEnv(config)), S.StrategyParams(table)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    for t in range(25):
        actions = jax.random.bernoulli(jax.random.PRNGKey(t), 0.2, (64,)).astype(jnp.int32)
        obs, state, reward, *_ = step(keys, state, actions, params)
        assert obs.shape == (64, 3) and np.all((obs >= 0) & (obs <= 1)) and np.all(np.isfinite(reward))
        assert np.all((state.fuel >= 0) & (state.fuel <= 1) & (state.tire >= 0) & (state.tire <= 1))


def test_new_table_values_do_not_retrace(table):
    @jax.jit
    @chex.assert_max_traces(n=1)
    def race(table):
        return S.rollout(S.seed_code_policy, table, CONFIG).t_total

    race(table)
    race(table.replace(lap_time=table.lap_time + 1.0, pit_loss=table.pit_loss * 2))


@pytest.mark.parametrize(
    "action, fuel, tire, printed, prose",
    [
        (S.BOX, 0.8, 0.8, 50.0, -40.0),
        (S.BOX, 0.3, 0.3, 50.0, 0.0),
        (S.BOX, 0.05, 0.05, -1000.0, 200.0),
        (S.STAY_OUT, 0.05, 0.05, 200.0, -1000.0),
        (S.STAY_OUT, 0.8, 0.8, -40.0, 50.0),
        (S.STAY_OUT, 0.3, 0.3, 0.0, 50.0),
        (S.STAY_OUT, 0.05, 0.8, 0.0, 0.0),  # one critical, one healthy: no case of Eq. 5 applies
    ],
)
def test_paper_reward_eq5_and_its_prose_reading(action, fuel, tire, printed, prose):
    args = (jnp.asarray(action), jnp.asarray(fuel), jnp.asarray(tire))
    assert float(S.paper_reward(*args, swapped=False)) == printed
    assert float(S.paper_reward(*args, swapped=True)) == prose


# ---------------------------------------------------------------------------------------------- exact DP
def brute_force(table, config):
    plans = jnp.asarray(list(itertools.product([0, 1], repeat=config.race_laps)), jnp.int32)
    results = jax.vmap(lambda plan: S.plan_policy_result(plan, table, config))(plans)
    return float(jnp.min(results.t_total))


@pytest.mark.parametrize("make_table", [S.synthetic_lap_table, linear_table])
def test_dp_matches_brute_force_over_all_plans(make_table):
    table = make_table()
    config = dataclasses.replace(CONFIG, race_laps=8)
    dp = S.dp_optimum(table, config)
    assert float(dp.t_total) == pytest.approx(brute_force(table, config), rel=1e-6)
    raced = S.plan_policy_result(dp.plan, table, config)
    assert float(raced.t_total) == pytest.approx(float(dp.t_total), rel=1e-6)
    assert float(dp.t_drive + dp.t_pit) == pytest.approx(float(dp.t_total), rel=1e-6)


def test_dp_matches_closed_form_on_linear_degradation():
    """Lap time A + beta * j at stint age j (beta > 0: convex), constant fuel use u: a stint lasts at most
    floor(1/u) laps and for s stops the best split is the most even one, so
    T(s) = N A + beta * sum_i L_i (L_i - 1) / 2 + s * stop_cost, minimised over feasible s."""
    base, wear_cost, fuel_cost, fuel_use, tire_use, stop_cost = 20.0, 5.0, 1.0, 0.3, 0.2, 1.5
    table = linear_table(base, wear_cost, fuel_cost, fuel_use, tire_use, pit_time=1.0, pit_loss=0.5)
    config = dataclasses.replace(CONFIG, race_laps=10)
    first_lap = base + fuel_cost  # full tank, new tire
    beta = wear_cost * tire_use - fuel_cost * fuel_use
    longest = int(np.floor(1 / fuel_use + 1e-9))
    n = config.race_laps
    best = np.inf
    for stops in range(n):
        stints, extra = divmod(n, stops + 1)
        lengths = [stints + 1] * extra + [stints] * (stops + 1 - extra)
        if max(lengths) > longest:
            continue
        total = n * first_lap + beta * sum(L * (L - 1) / 2 for L in lengths) + stops * stop_cost
        if total < best:
            best, best_stops = total, stops
    dp = S.dp_optimum(table, config)
    assert float(dp.t_total) == pytest.approx(best, rel=1e-6)
    assert int(dp.stops) == best_stops == 4


def test_dp_from_a_part_used_start(table):
    config = dataclasses.replace(CONFIG, race_laps=6)
    dp = S.dp_optimum(table, config, fuel0=0.4, tire0=0.3)
    plans = jnp.asarray(list(itertools.product([0, 1], repeat=6)), jnp.int32)

    def race(plan):
        state = S.start_state(fuel=0.4, tire=0.3)

        def lap(carry, action):
            state, over = carry
            _, nxt, _, term, _ = drive(state, action, table, config)
            nxt = jax.tree_util.tree_map(lambda a, b: jnp.where(over, a, b), state, nxt)
            return (nxt, over | term), None

        (final, _), _ = jax.lax.scan(lap, (state, jnp.asarray(False)), plan)
        return final.race_time

    assert float(dp.t_total) == pytest.approx(float(jnp.min(jax.vmap(race)(plans))), rel=1e-6)


# ---------------------------------------------------------------------------------------------- baselines
def test_baselines_on_the_default_race(table):
    dp = S.dp_optimum(table, CONFIG)
    never = S.rollout(S.never_pit_policy, table, CONFIG)
    theta, threshold = S.best_threshold(table, CONFIG)
    seed_rule = S.rollout(S.seed_code_policy, table, CONFIG)
    assert int(dp.stops) >= 1 and bool(never.dnf)  # a full tank does not last 10 laps
    assert not bool(threshold.dnf) and 0 < float(theta) < 1
    for result in (threshold, seed_rule, never):
        assert float(result.t_total) >= float(dp.t_total) - 1e-3


# ------------------------------------------------------------------------------- track length and rates
def test_length_scale_scales_the_lap_and_is_observed(table):
    config = dataclasses.replace(CONFIG, length_scale=(0.5, 1.7), observe_rates=True)
    assert config.obs_dim == 5
    short, long = S.start_state(scale=0.5), S.start_state(scale=1.5)
    base = [float(x) for x in table.lookup(jnp.asarray(1.0), jnp.asarray(1.0))]
    for state, k in ((short, 0.5), (long, 1.5)):
        obs = S.observe(state, table, config)
        np.testing.assert_allclose(obs[3:], [k * base[1], k * base[2]], rtol=1e-5)  # this lap's fuel and wear
        info = drive(state, S.STAY_OUT, table, config)[4]
        assert float(info["lap_seconds"]) == pytest.approx(k * base[0], rel=1e-5)
    # the env raced at scale 1.5 equals the scaled table raced at scale 1 (what the per-track DP plans on)
    scaled = S.scaled_table(table, 1.5)
    raced = S.rollout(S.never_pit_policy, table, CONFIG, S.start_state(scale=1.5))
    never = S.rollout(S.never_pit_policy, scaled, CONFIG)
    assert float(raced.t_total) == pytest.approx(float(never.t_total), rel=1e-5)
    # resets draw the scale from the range
    env, params = S.StrategyEnv(config), S.StrategyParams(table)
    scales = jax.vmap(lambda k: env.reset(k, params)[1].scale)(jax.random.split(jax.random.PRNGKey(1), 256))
    assert 0.5 <= float(scales.min()) < 0.6 and 1.6 < float(scales.max()) <= 1.7
    with pytest.raises(ValueError, match="length_scale"):
        dataclasses.replace(CONFIG, length_scale=(0.0, 1.0))


def test_best_threshold_sits_inside_its_tie(table):
    thetas = jnp.linspace(0.0, 1.0, 201)
    theta, best = S.best_threshold(table, CONFIG, thetas)
    same = [bool(jnp.all(S.rollout(S.threshold_policy(t), table, CONFIG).actions == best.actions))
            for t in (float(theta) - 0.01, float(theta) + 0.01)]
    assert all(same)  # its neighbours give the same plan: not at the edge of the tie
    results = jax.vmap(lambda t: S.rollout(S.threshold_policy(t), table, CONFIG).t_total)(thetas)
    assert float(best.t_total) == pytest.approx(float(results.min()), rel=1e-6)


# ------------------------------------------------------------------------------------------ fuel reserve
def test_fuel_margin_makes_a_lap_into_the_reserve_a_dnf(table):
    config = dataclasses.replace(CONFIG, fuel_margin=0.3)
    _, used, _ = (float(x) for x in table.lookup(jnp.asarray(0.2), jnp.asarray(0.9)))
    enough, short = S.start_state(fuel=1.31 * used, tire=0.9), S.start_state(fuel=1.29 * used, tire=0.9)
    assert not bool(drive(enough, S.STAY_OUT, table, config)[1].dnf)
    assert bool(drive(short, S.STAY_OUT, table, config)[1].dnf)
    assert not bool(drive(short, S.STAY_OUT, table, CONFIG)[1].dnf)  # without the reserve it makes the line
    with pytest.raises(ValueError, match="fuel_margin"):
        dataclasses.replace(CONFIG, fuel_margin=-0.1)


@pytest.mark.parametrize("margin, stops", [(0.0, 2), (0.1, 2), (0.4, 3)])
def test_dp_with_a_fuel_margin_matches_brute_force_and_keeps_the_reserve(margin, stops):
    """This table burns 0.3 a lap and gets faster as the tank empties, so the fewest stops win: a stint lasts 3
    laps (8 laps: 2 stops), and with a reserve of 0.4 laps only 2 (the third lap starts at 0.4 < 1.4 x 0.3)."""
    table = linear_table(wear_cost=0.5)
    config = dataclasses.replace(CONFIG, race_laps=8, fuel_margin=margin)
    dp = S.dp_optimum(table, config)
    assert float(dp.t_total) == pytest.approx(brute_force(table, config), rel=1e-6)
    raced = S.plan_policy_result(dp.plan, table, config)
    assert not bool(raced.dnf) and float(raced.t_total) == pytest.approx(float(dp.t_total), rel=1e-6)
    assert int(dp.stops) == stops


def test_rate_spread_draws_each_tracks_factors_and_the_strategist_reads_them(table):
    config = dataclasses.replace(CONFIG, rate_spread=0.15, observe_rates=True)
    env, params = S.StrategyEnv(config), S.StrategyParams(table)
    states = jax.vmap(lambda k: env.reset(k, params)[1])(jax.random.split(jax.random.PRNGKey(2), 512))
    factors = np.stack([np.asarray(states.time_factor), np.asarray(states.fuel_factor),
                        np.asarray(states.tire_factor)])
    assert np.all((factors >= 0.85) & (factors <= 1.15)) and np.all(factors.min(1) < 0.87)
    assert np.all(factors.max(1) > 1.13)
    assert abs(np.corrcoef(factors[1], factors[2])[0, 1]) < 0.15  # drawn independently
    state = S.start_state(scale=1.2, factors=(0.9, 1.1, 0.95))
    lap_time, used, worn = (float(x) for x in table.lookup(jnp.asarray(1.0), jnp.asarray(1.0)))
    np.testing.assert_allclose(S.observe(state, table, config)[3:], [1.2 * 1.1 * used, 1.2 * 0.95 * worn], rtol=1e-5)
    info = drive(state, S.STAY_OUT, table, config)[4]
    assert float(info["lap_seconds"]) == pytest.approx(1.2 * 0.9 * lap_time, rel=1e-5)
    assert np.all(np.asarray(S.StrategyEnv(CONFIG).reset(KEY, params)[1].fuel_factor) == 1.0)  # default: none
    with pytest.raises(ValueError, match="rate_spread"):
        dataclasses.replace(CONFIG, rate_spread=1.0)


def test_tire_floor_makes_a_lap_on_a_worn_set_a_dnf_and_the_dp_stops_before_it(table):
    config = dataclasses.replace(CONFIG, tire_floor=0.3)
    assert bool(drive(S.start_state(fuel=0.9, tire=0.29), S.STAY_OUT, table, config)[1].dnf)
    assert not bool(drive(S.start_state(fuel=0.9, tire=0.31), S.STAY_OUT, table, config)[1].dnf)
    # This table wears 0.2 a lap at almost no cost and burns 0.1: 8 laps need no stop, but with the floor a set
    # lasts 4 laps (the fifth would start at 0.2 < 0.3), so one
    lean = linear_table(wear_cost=0.1, fuel_use=0.1)
    short = dataclasses.replace(CONFIG, race_laps=8)
    for floor, stops in ((0.0, 0), (0.3, 1)):
        floored = dataclasses.replace(short, tire_floor=floor)
        dp = S.dp_optimum(lean, floored)
        assert int(dp.stops) == stops
        assert float(dp.t_total) == pytest.approx(brute_force(lean, floored), rel=1e-6)
        assert not bool(S.plan_policy_result(dp.plan, lean, floored).dnf)
    with pytest.raises(ValueError, match="tire_floor"):
        dataclasses.replace(CONFIG, tire_floor=1.0)
