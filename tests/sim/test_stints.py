"""Stint strategy env: lap semantics, safety cars, penalties, the exact expectimax against a brute force that
plays the env itself, Monte Carlo agreement, and the ordering hindsight <= expectimax <= baselines."""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.errors import ConfigError
from jaxrace.sim import stint_references as R
from jaxrace.sim import stints as S
from jaxrace.sim.wrappers import AutoReset

KEY = jax.random.PRNGKey(0)
CONFIG = S.StintConfig()
PARAMS = S.default_params()
ENV = S.StintEnv(CONFIG)
# a short race for the solver checks: 8 laps, a 4-lap tank (at least one stop), SCs of 2-3 laps
SMALL = S.StintConfig(race_laps=8, tank_laps=4, fuel_options=(0.5, 0.75, 1.0), sc_length=(2, 3))
SMALL_PARAMS = S.default_params(sc_rate=0.15)


def on_lap(lap, fuel, age=0, compound=S.MEDIUM, sc_laps=None, config=CONFIG, used=None):
    """A state at the start of `lap` (0-based) with `fuel` quanta on a set `age` half-laps old."""
    sc = np.zeros(config.race_laps, np.int32) if sc_laps is None else np.asarray(sc_laps, np.int32)
    state = S.start_state(jnp.asarray(sc))
    used = (1 << compound) if used is None else used
    return state.replace(lap=jnp.asarray(lap, jnp.int32), on_grid=jnp.asarray(False), fuel=jnp.asarray(fuel, jnp.int32),
                         age=jnp.asarray(age, jnp.int32), compound=jnp.asarray(compound, jnp.int32),
                         used=jnp.asarray(used, jnp.int32))


def sc_at(lap, ages, config=CONFIG):
    """SC ages of a race with one SC starting on `lap` (0-based)."""
    sc = np.zeros(config.race_laps, np.int32)
    sc[lap: lap + len(ages)] = ages
    return sc


def drive(state, action, env=ENV, params=PARAMS):
    return env.step(KEY, state, jnp.asarray(action, jnp.int32), params)


# ------------------------------------------------------------------------------------------ configuration
def test_bad_configuration_names_the_field():
    with pytest.raises(ConfigError, match="fuel_options"):
        S.StintConfig(tank_laps=12, fuel_options=(0.3, 1.0))  # 0.3 tank is 7.2 quanta
    with pytest.raises(ConfigError, match="fuel_options"):
        S.StintConfig(fuel_options=(0.5, 1.5))
    with pytest.raises(ConfigError, match="fuel_options"):
        S.StintConfig(fuel_options=(0.0, 1.0))
    with pytest.raises(ConfigError, match="sc_length"):
        S.StintConfig(sc_length=(3, 2))
    with pytest.raises(ConfigError, match="sc_rate"):
        S.default_params(sc_rate=-0.1)
    with pytest.raises(ConfigError, match="sc_rate"):
        S.validate(PARAMS.replace(sc_rate=jnp.asarray(1.5)))
    with pytest.raises(ConfigError, match="supersoft"):
        S.compound_index("supersoft")
    with pytest.raises(ConfigError, match="supersoft"):
        S.box_action("supersoft", 1.0, CONFIG)
    with pytest.raises(ConfigError, match="wear_per_lap"):
        S.default_params(wear_per_lap=(0.1, 0.05))
    with pytest.raises(ConfigError, match="sc_stop_share"):
        S.default_params(sc_stop_share=1.2)
    with pytest.raises(ConfigError, match="sc_stop_share"):
        S.validate(PARAMS.replace(sc_stop_share=jnp.asarray(-0.1)))
    with pytest.raises(ConfigError, match="wear_fuel"):
        S.default_params(wear_fuel=-0.5)
    with pytest.raises(ConfigError, match="lane_loss_sc_s"):
        S.default_params(lane_loss_sc_s=4.0)  # folded into sc_stop_share
    assert S.compound_index("hard") == 2 and S.box_action("hard", 1.0, CONFIG) == CONFIG.num_actions - 1


# ------------------------------------------------------------------------------------------ env semantics
def test_grid_step_sets_up_the_car_at_no_cost():
    obs, state = ENV.reset(KEY, PARAMS)
    assert obs.shape == (CONFIG.obs_dim,) and bool(state.on_grid) and float(obs[11]) == 1.0
    _, car, reward, done, info = drive(state, S.STAY_OUT)
    assert int(car.compound) == S.MEDIUM and int(car.fuel) == CONFIG.fuel_quanta and int(car.lap) == 0
    assert float(info["lap_seconds"]) == 0.0 and float(reward) == 0.0 and not bool(done)
    _, car, _, _, _ = drive(state, S.box_action("soft", 0.5, CONFIG))
    assert int(car.compound) == 0 and int(car.fuel) == CONFIG.fuel_quanta // 2 and int(car.stops) == 0
    assert not bool(car.on_grid) and int(car.age) == 0 and int(car.used) == 0


def test_a_stop_costs_more_the_more_fuel_it_adds():
    entry = CONFIG.option_quanta[0] + 1  # at the pit entry: a little above the smallest option
    state = on_lap(5, fuel=entry + 2, age=10)
    seconds = [float(drive(state, S.box_action("medium", fill, CONFIG))[4]["lap_seconds"])
               for fill in CONFIG.fuel_options]
    stay = float(drive(state, S.STAY_OUT)[4]["lap_seconds"])
    added = [max(q - entry, 0) / CONFIG.fuel_quanta for q in CONFIG.option_quanta]
    expected = [stay + float(PARAMS.lane_loss_s + PARAMS.tyre_change_s + PARAMS.refuel_s * a) for a in added]
    np.testing.assert_allclose(seconds, expected, rtol=1e-5)
    assert np.all(np.diff(seconds) > 0)
    _, nxt, _, _, _ = drive(state, S.box_action("soft", CONFIG.fuel_options[0], CONFIG))
    assert int(nxt.fuel) == entry and int(nxt.compound) == 0 and int(nxt.age) == 0  # nothing drained
    # under a SC the whole stop (lane, refuel, tyres) costs sc_stop_share of the green one; the SC lap used a
    # quantum less, so one quantum less is added
    sc = on_lap(5, fuel=entry + 2, age=10, sc_laps=sc_at(5, [1, 2]))
    share = float(PARAMS.sc_stop_share)
    assert 0.0 < share < 1.0
    for fill, q in zip(CONFIG.fuel_options, CONFIG.option_quanta):
        sc_stop = float(drive(sc, S.box_action("hard", fill, CONFIG))[4]["lap_seconds"]) - float(PARAMS.sc_lap_s)
        green = float(PARAMS.lane_loss_s + PARAMS.tyre_change_s
                      + PARAMS.refuel_s * max(q - entry - 1, 0) / CONFIG.fuel_quanta)
        assert sc_stop == pytest.approx(share * green, rel=1e-5)
    no_discount = PARAMS.replace(sc_stop_share=jnp.asarray(1.0))
    assert float(S.stop_cost_s(0, CONFIG.fuel_quanta, True, no_discount, CONFIG)) == pytest.approx(
        float(S.stop_cost_s(0, CONFIG.fuel_quanta, False, PARAMS, CONFIG)))


def test_compounds_differ_in_pace_and_wear():
    new = [float(S.green_lap_s(20, 0, c, PARAMS, CONFIG)) for c in range(3)]
    assert new[0] < new[1] < new[2]  # softs fastest on new tyres
    after_4 = [float(S.tyre_level(4, 8, c, PARAMS, CONFIG)) for c in range(3)]
    assert after_4[0] < after_4[1] < after_4[2]  # ... and wear fastest
    assert float(PARAMS.wear_per_lap[0]) >= 1.8 * float(PARAMS.wear_per_lap[1])
    # a long stint on softs runs into the cliff: lap time convex in age, well past the linear part
    light = PARAMS.replace(wear_fuel=jnp.asarray(0.0))
    to_zero = int(1 / float(PARAMS.wear_per_lap[0]) + 1e-6)  # laps until the level reaches 0 (no fuel effect)
    laps = np.asarray(S.green_lap_s(0, 2 * np.arange(to_zero + 1), 0, light, CONFIG))
    assert np.all(np.diff(laps, 2) >= -1e-5) and laps[-1] - laps[0] > 2 * float(PARAMS.deg_s[0])
    # a heavy car wears its tyres faster: the same 4 laps leave less tyre on a full tank than on a short fill
    heavy = PARAMS.replace(wear_fuel=jnp.asarray(0.5))
    full = float(S.tyre_level(CONFIG.fuel_quanta - 8, 8, 1, heavy, CONFIG))
    short = float(S.tyre_level(CONFIG.option_quanta[0] - 8, 8, 1, heavy, CONFIG))
    assert full < short < 1.0
    # fuel is mass
    full, empty = S.green_lap_s(CONFIG.fuel_quanta, 0, 1, PARAMS, CONFIG), S.green_lap_s(0, 0, 1, PARAMS, CONFIG)
    assert float(full - empty) == pytest.approx(float(PARAMS.fuel_mass_s))
    # a green lap uses two quanta and two half-laps of wear, a SC lap one each and takes sc_lap_s
    _, green, _, _, info = drive(on_lap(3, fuel=10, age=4), S.STAY_OUT)
    assert (int(green.fuel), int(green.age)) == (8, 6)
    _, slow, _, _, info = drive(on_lap(3, fuel=10, age=4, sc_laps=sc_at(3, [1])), S.STAY_OUT)
    assert (int(slow.fuel), int(slow.age)) == (9, 5)
    assert float(info["lap_seconds"]) == pytest.approx(float(PARAMS.sc_lap_s))


def test_tyre_level_is_the_wear_summed_lap_by_lap():
    """The lattice claim: (fuel, age, compound) fix the level, whatever mix of green and SC laps got there."""
    sc = np.zeros(CONFIG.race_laps, np.int32)
    sc[4:7] = [1, 2, 3]
    params = PARAMS.replace(wear_fuel=jnp.asarray(0.5))
    state = on_lap(2, fuel=10, age=6, sc_laps=sc)
    compound, fill = 1, CONFIG.option_quanta[-1]
    _, state, _, _, _ = drive(state, S.box_action(compound, CONFIG.fuel_options[-1], CONFIG), params=params)
    fuel, worn = float(state.fuel), 0.0
    wear, heavy, q = float(params.wear_per_lap[compound]), float(params.wear_fuel), CONFIG.fuel_quanta
    for lap in range(3, 11):
        _, state, _, _, _ = drive(state, S.STAY_OUT, params=params)
        for _ in range(1 if sc[lap] else 2):  # the half-laps driven, each at its midpoint fuel
            worn += wear / 2 * (1 + heavy * (fuel - 0.5) / q)
            fuel -= 1
        assert int(state.fuel) == fuel and int(state.age) + int(state.fuel) == fill  # fitted with fuel + age
        level = float(S.tyre_level(state.fuel, state.age, compound, params, CONFIG))
        assert level == pytest.approx(max(1 - worn, 0.0), abs=1e-5)
    assert 0.0 < level < 1 - 6.5 * wear - 1e-3  # 6.5 laps' wear (3 SC laps count half), more on a heavy car


def test_safety_cars_are_seeded_and_do_not_depend_on_the_policy():
    keys = S.race_keys(512, 3)
    draw = jax.jit(jax.vmap(lambda k: ENV.reset(k, PARAMS)[1].sc_laps))
    first, again = np.asarray(draw(keys)), np.asarray(draw(keys))
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first[0], first[1]) or not np.array_equal(first[2], first[3])
    # lap 1 and the last lap never start one; lengths within sc_length; ages count up by one
    assert np.all(first[:, 0] == 0) and np.all(first[:, -1] != 1)
    lo, hi = CONFIG.sc_length
    assert first.max() <= hi and 0.6 <= np.mean(first.max(1) > 0) <= 0.8  # most races, not all, see a SC
    steps = np.diff(first, axis=1)
    assert np.all((steps == 1) | (first[:, 1:] <= 1))
    ends = (first[:, :-1] > 0) & (first[:, 1:] != first[:, :-1] + 1)  # a SC ended after a full length
    assert np.all(first[:, :-1][ends] >= lo)
    # two policies race the same SCs
    never = ENV.race(lambda obs: jnp.asarray(0), PARAMS, keys=keys[:64])
    boxer = ENV.race(lambda obs: jnp.asarray(S.box_action("soft", 1.0, CONFIG)), PARAMS, keys=keys[:64])
    np.testing.assert_array_equal(never.sc_laps, first[:64])
    np.testing.assert_array_equal(boxer.sc_laps, first[:64])
    # the fixed evaluation races are the same every call
    a, b = ENV.race(lambda obs: jnp.asarray(0), PARAMS), ENV.race(lambda obs: jnp.asarray(0), PARAMS)
    assert a.t_total.shape == (CONFIG.eval_races,) and np.array_equal(a.t_total, b.t_total)


def test_running_dry_is_a_dnf():
    state = on_lap(6, fuel=1, age=8)  # a green lap needs 2 quanta
    _, nxt, reward, done, info = drive(state, S.box_action("soft", 1.0, CONFIG))
    assert bool(nxt.dnf) and bool(done) and bool(info["terminated"]) and not bool(info["truncated"])
    assert float(info["lap_seconds"]) == CONFIG.dnf_penalty_s and int(nxt.stops) == 0
    # the same fuel lasts a SC lap
    sc = on_lap(6, fuel=1, age=8, sc_laps=sc_at(5, [1, 2]))
    assert not bool(drive(sc, S.STAY_OUT)[1].dnf)
    # no fuel stop: a full tank (12 laps) does not last 25 and the race ends in a DNF
    never = ENV.race(lambda obs: jnp.asarray(0), PARAMS)
    assert float(never.dnf_rate) > 0.9 and float(never.mean_t_total) > CONFIG.dnf_penalty_s


def test_two_compound_rule_disqualifies_one_compound_races():
    config = dataclasses.replace(SMALL, require_two_compounds=True)
    env = S.StintEnv(config)
    last = config.race_laps - 1
    one = on_lap(last, fuel=4, compound=1, config=config, used=0b010)
    _, nxt, _, done, info = drive(one, S.STAY_OUT, env)
    assert bool(done) and bool(nxt.dq) and float(info["lap_seconds"]) > config.dq_penalty_s
    two = on_lap(last, fuel=4, compound=1, config=config, used=0b011)
    assert not bool(drive(two, S.STAY_OUT, env)[1].dq)
    # a set fitted at the last stop but never driven does not count
    assert bool(drive(one, S.box_action("soft", 1.0, config), env)[1].dq)
    # without the rule nothing happens
    assert not bool(drive(one, S.STAY_OUT, S.StintEnv(SMALL))[1].dq)


def test_return_is_affine_in_race_time_and_obs_stay_in_range():
    env = AutoReset(S.StintEnv(SMALL))
    keys = S.race_keys(128, 5)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, SMALL_PARAMS)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    returns, done_returns, done_times = np.zeros(128), [], []
    for t in range(40):
        actions = jax.random.randint(jax.random.PRNGKey(t), (128,), 0, SMALL.num_actions)
        actions = jnp.where(jax.random.bernoulli(jax.random.PRNGKey(100 + t), 0.7, (128,)), 0, actions)
        obs, state, reward, done, info = step(keys, state, actions, SMALL_PARAMS)
        assert obs.shape == (128, SMALL.obs_dim) and np.all((obs >= 0) & (obs <= 1))
        returns += np.asarray(reward)
        for i in np.flatnonzero(np.asarray(done)):
            done_returns.append(returns[i])
            done_times.append(float(info["race_time"][i]))
            returns[i] = 0.0
    assert len(done_returns) > 50
    expected = -(np.asarray(done_times) - SMALL.race_laps * float(SMALL_PARAMS.base_lap_s)) / SMALL.reward_scale_s
    np.testing.assert_allclose(done_returns, expected, rtol=1e-4, atol=1e-3)  # finished, DNF or DQ alike


# ------------------------------------------------------------------------------------------ brute force
def sc_scenarios(config, rate):
    """Every SC sequence of the race with its probability, straight from the generative description."""
    n, (lo, hi) = config.race_laps, config.sc_length
    out = []

    def grow(k, remaining, seq, prob):
        if k == n:
            out.append((seq, prob))
        elif remaining > 0:
            grow(k + 1, remaining - 1, seq + (seq[-1] + 1,), prob)
        elif 1 <= k <= n - 2:
            for length in range(lo, hi + 1):
                grow(k + 1, length - 1, seq + (1,), prob * rate / (hi - lo + 1))
            grow(k + 1, 0, seq + (0,), prob * (1 - rate))
        else:
            grow(k + 1, 0, seq + (0,), prob)

    grow(0, 0, (), 1.0)
    return out


def brute_force(env, params):
    """Plain recursive expectimax: every action through env.step, every SC outcome with its exact
    probability given the SC laps seen so far."""
    config = env.config
    scenarios = sc_scenarios(config, float(params.sc_rate))
    step_all = jax.jit(jax.vmap(env.step, in_axes=(None, None, 0, None)))
    actions = jnp.arange(config.num_actions)
    memo = {}

    def next_lap(prefix):
        dist = defaultdict(float)
        for seq, prob in scenarios:
            if seq[: len(prefix)] == prefix:
                dist[seq[len(prefix)]] += prob
        total = sum(dist.values())
        return [(age, prob / total) for age, prob in dist.items()]

    def value(state, prefix):
        key = (prefix, *(int(getattr(state, f)) for f in ("lap", "on_grid", "fuel", "age", "compound", "used")))
        if key not in memo:
            sc = np.zeros(config.race_laps, np.int32)
            sc[: len(prefix)] = prefix
            state = state.replace(sc_laps=sc, sc_mask=sc > 0)
            _, nxt, _, done, info = step_all(KEY, state, actions, params)
            nxt = jax.tree_util.tree_map(np.asarray, nxt)
            seconds, done = np.asarray(info["lap_seconds"], np.float64), np.asarray(done)
            best = math.inf
            for a in range(config.num_actions):
                total = seconds[a]
                if not done[a]:
                    child = jax.tree_util.tree_map(lambda x, a=a: x[a], nxt)
                    total += sum(p * value(child, prefix + (age,)) for age, p in next_lap(prefix))
                best = min(best, total)
            memo[key] = best
        return memo[key]

    return value(S.start_state(np.zeros(config.race_laps, np.int32)), ())


@pytest.mark.parametrize("two_compounds", [False, True])
def test_expectimax_equals_a_brute_force_through_the_env(two_compounds):
    config = S.StintConfig(race_laps=4, tank_laps=2, fuel_options=(0.5, 1.0), sc_length=(1, 2),
                           require_two_compounds=two_compounds, dq_penalty_s=100.0)
    params = S.default_params(sc_rate=0.3, wear_per_lap=(0.3, 0.15, 0.1), wear_fuel=0.8, lane_loss_s=15.0,
                              sc_stop_share=0.3)
    env = S.StintEnv(config)
    result = R.expectimax(params, config)
    assert float(result.value) == pytest.approx(brute_force(env, params), abs=1e-3)


# ------------------------------------------------------------------------------------ references, baselines
@pytest.fixture(scope="module")
def small_races():
    """The expectimax policy and a hindsight bound on 2000 sampled races of the short race."""
    keys = S.race_keys(2000, 11)
    sc = jax.vmap(lambda k: S.draw_safety_cars(k, SMALL_PARAMS.sc_rate, SMALL))(keys)
    result = jax.jit(R.expectimax, static_argnums=1)(SMALL_PARAMS, SMALL)
    raced = S.evaluate_sc(R.table_policy(result, SMALL), SMALL_PARAMS, SMALL, sc)
    bound = jax.jit(jax.vmap(lambda m: R.hindsight(SMALL_PARAMS, SMALL, m)))(sc > 0)
    return sc, result, raced, bound


def sem(x):
    return float(np.std(np.asarray(x)) / np.sqrt(np.size(x)))


def test_expectimax_value_matches_its_policy_raced_in_the_env(small_races):
    sc, result, raced, _ = small_races
    assert float(raced.dnf_rate) == 0.0 and 0 < float(jnp.mean(raced.sc_stops))  # it boxes under some SCs
    assert abs(float(raced.mean_t_total) - float(result.value)) < 4 * sem(raced.t_total)
    # the env's own race() gives the same numbers on the same keys
    env = S.StintEnv(SMALL)
    again = env.race(R.table_policy(result, SMALL), SMALL_PARAMS, reads_state=True, keys=S.race_keys(2000, 11)[:64])
    np.testing.assert_allclose(again.t_total, raced.t_total[:64], rtol=1e-6)


def test_hindsight_bounds_every_race_and_expectimax_beats_the_baselines(small_races):
    sc, result, raced, bound = small_races
    assert np.all(np.asarray(bound) <= np.asarray(raced.t_total) + 1e-3)
    assert float(jnp.mean(bound)) < float(result.value)  # knowing the SCs is worth something here
    rules = R.fixed_rule_grid(SMALL, thetas=(0.0, 0.3, 0.5), end_guards=(0, 2))
    _, rule, searched = R.best_fixed_rule(SMALL_PARAMS, SMALL, sc, rules=rules, search_races=256, top=4)
    assert searched == 3 * 2 * 3 * 3 * 3 * 3
    plans = R.search_open_loop(SMALL_PARAMS, SMALL, sc, top=16, windows=(2,))
    value = float(result.value)
    for name, times in (("rule", rule.t_total), ("open loop", plans.best_t), ("open loop + SC", plans.sc_best_t),
                        ("worst sensible", plans.worst_t)):
        assert float(jnp.mean(times)) >= value - 4 * sem(times), name
    # paired on the same races: the optimum's realised time is not behind any baseline's on average
    assert float(jnp.mean(plans.best_t - raced.t_total)) > -4 * sem(plans.best_t - raced.t_total)


def test_open_loop_plans_race_as_enumerated():
    plans, cliff_laps, stops, shortest = R.enumerate_plans(SMALL_PARAMS, SMALL)
    assert int(np.min(stops)) >= 1 and {1, 2, 3} <= set(np.unique(stops).tolist())  # a 4-lap tank: no 0-stop plan
    green = jnp.zeros((1, SMALL.race_laps), jnp.int32)
    times = R.plans_t_total(plans, SMALL_PARAMS, SMALL, green, batch_size=512)
    assert float(jnp.max(times)) < SMALL.dnf_penalty_s  # every enumerated plan finishes on a green race
    best = R.take(plans, int(jnp.argmin(times[:, 0])))
    assert "grid:" in R.describe_plan(best, SMALL)
    # with no SC the expectimax optimum and the best plan coincide when sc_rate is 0
    calm = SMALL_PARAMS.replace(sc_rate=jnp.asarray(0.0))
    assert float(R.expectimax(calm, SMALL).value) == pytest.approx(float(
        jnp.min(R.plans_t_total(plans, calm, SMALL, green, batch_size=512))), abs=1e-2)
    assert cliff_laps.shape == stops.shape == shortest.shape and shortest.min() >= 1 and shortest.max() <= 4


def test_the_sc_window_brings_forward_only_a_stop_the_plan_has():
    # one stop on lap 3 (0-based) of 8. After it no stop is left: a SC on laps 6-7, within the window of the
    # race's end, must not conjure one (it did: "no stop" was read as a stop due on lap 8)
    plan = R.Plan(stop_laps=jnp.full((R.MAX_STOPS,), SMALL.race_laps).at[0].set(3),
                  compounds=jnp.full((R.MAX_STOPS + 1,), 1), fills=jnp.full((R.MAX_STOPS + 1,), 2))
    sc = jnp.zeros((SMALL.race_laps,), jnp.int32).at[6].set(1).at[7].set(2)
    stats = S.evaluate_sc(R.plan_policy(plan, SMALL, sc_window=2), SMALL_PARAMS, SMALL, sc[None])
    boxed = np.asarray(stats.actions[0, 1:]) > 0
    assert boxed.tolist() == [False, False, False, True, False, False, False, False]
