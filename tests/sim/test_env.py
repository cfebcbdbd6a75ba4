"""Race environment behaviour under jit(vmap(...)): laps, pit stops, resources, contact, bad input."""

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jaxrace.sim import expert
from jaxrace.sim.env import EnvConfig, EnvParams, RaceEnv, validate_params
from jaxrace.sim.race import RaceParams
from jaxrace.sim.track import point_at

ENV = RaceEnv(EnvConfig())
PARAMS = ENV.default_params()
KEY = jax.random.PRNGKey(0)


@functools.partial(jax.jit, static_argnames=("env", "steps", "box_from"))
def drive_expert(env, params, state, steps, box_from=-1, pace=1.0):
    """Roll the scripted expert for `steps`; box requested from step `box_from` on (-1 = never)."""
    profile = expert.speed_profile(state.track, params)

    def body(state, t):
        box = jnp.where((box_from >= 0) & (t >= box_from), 1.0, 0.0)
        action = expert.expert_action(state, params, profile, box=box, pace=pace)
        _, state, reward, done, info = env.step(KEY, state, action, params)
        return state, (info, reward, done)

    return jax.lax.scan(body, state, jnp.arange(steps))


@functools.partial(jax.jit, static_argnames=("env", "steps"))
def drive_constant(env, params, state, action, steps):
    def body(state, _):
        _, state, reward, done, info = env.step(KEY, state, action, params)
        return state, (info, reward, done)

    return jax.lax.scan(body, state, None, steps)


def reset(env=ENV, params=PARAMS, key=KEY):
    return jax.jit(env.reset)(key, params)[1]


def test_shapes_and_dtypes_under_jit_vmap():
    env = RaceEnv(EnvConfig(num_cars=2))
    params = env.default_params()
    keys = jax.random.split(KEY, 5)
    obs, state = jax.jit(jax.vmap(env.reset, (0, None)))(keys, params)
    assert obs.features.shape == (5, 2, env.num_features) and obs.features.dtype == jnp.float32
    action = jnp.zeros((5, 2, 4))
    step = jax.jit(jax.vmap(env.step, (0, 0, 0, None)))
    obs, state, reward, done, info = step(keys, state, action, params)
    assert reward.shape == (5, 2) and reward.dtype == jnp.float32
    assert done.shape == (5,) and done.dtype == jnp.bool_
    assert info["fuel"].shape == (5, 2) and info["terminated"].shape == (5,)
    assert len(env.feature_names()) == env.num_features


def test_deterministic():
    state = reset()
    a = drive_expert(ENV, PARAMS, state, 300)
    b = drive_expert(ENV, PARAMS, state, 300)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def three_laps():
    state = reset()
    final, (info, reward, done) = drive_expert(ENV, PARAMS, state, 5000)
    return state, final, jax.tree_util.tree_map(np.asarray, info)


def test_expert_laps_counted_exactly_once(three_laps):
    start, final, info = three_laps
    length = float(start.track.length)
    laps = int(info["lap"][-1, 0])
    assert laps >= 3
    assert info["lap_completed"][:, 0].sum() == laps
    # every completion coincides with progress passing a multiple of the lap length
    progress = info["progress"][:, 0]
    assert int(progress[-1] // length) == laps
    assert not info["off_track"].any() and not info["shortcut"].any()
    # lap times add up to the clock at the last line crossing (simulated time, dt = 1/50 s)
    lap_times = info["lap_time"][info["lap_completed"][:, 0], 0]
    assert lap_times.shape == (laps,)
    last = np.nonzero(info["lap_completed"][:, 0])[0][-1]
    np.testing.assert_allclose(lap_times.sum(), info["race_time"][last, 0], atol=PARAMS.race.dt)
    assert np.all((lap_times > 10) & (lap_times < 60))


def test_race_finishes_after_num_laps():
    params = PARAMS.replace(race=PARAMS.race.replace(num_laps=2))
    state = reset(params=params)
    final, (info, _, done) = drive_expert(ENV, params, state, 4000)
    done, info = np.asarray(done), jax.tree_util.tree_map(np.asarray, info)
    first = np.argmax(done)
    assert done.any() and info["terminated"][first] and not info["truncated"][first]
    assert info["lap"][first, 0] == 2 and info["finished"][first, 0]


def _wrong_way_action(state, params):
    """Follow the centreline backwards at a gentle 12 m/s."""
    look = 10.0
    target, _, _ = point_at(state.track, state.race.s - look)
    alpha = jnp.arctan2(target[:, 1] - state.car.y, target[:, 0] - state.car.x) - state.car.yaw
    alpha = (alpha + jnp.pi) % (2 * jnp.pi) - jnp.pi
    steer = jnp.clip(jnp.arctan2(2 * params.car.wheelbase * jnp.sin(alpha), look) / params.car.max_steer, -1, 1)
    err = 12.0 - state.car.speed
    return jnp.stack([steer, jnp.clip(err, 0, 1), jnp.clip(-err, 0, 1), 0 * steer], -1)


def test_driving_backwards_never_counts():
    state = reset()
    state = state.replace(car=state.car.replace(yaw=state.car.yaw + jnp.pi))

    @jax.jit
    def wrong_way(state):
        def body(state, _):
            _, state, r, d, info = ENV.step(KEY, state, _wrong_way_action(state, PARAMS), PARAMS)
            return state, (info, r)

        return jax.lax.scan(body, state, None, 4500)

    final, (info, reward) = wrong_way(state)
    info = jax.tree_util.tree_map(np.asarray, info)
    assert not info["crashed"].any() and not info["off_track"].any()
    assert info["progress"][-1, 0] < -float(state.track.length)  # more than a lap the wrong way
    assert info["lap"].max() == 0 and not info["lap_completed"].any()
    assert np.asarray(reward).sum() < 0
    # turn round again and drive forwards: the first line crossing is not a lap, nor are the re-crossings
    turned = final.replace(car=final.car.replace(speed=jnp.zeros(1), yaw=final.car.yaw + jnp.pi))
    back, (info2, _, _) = drive_expert(ENV, PARAMS, turned, 3000)
    info2 = jax.tree_util.tree_map(np.asarray, info2)
    assert info2["progress"][-1, 0] > info["progress"][-1, 0] + 1000  # really drove forwards again
    assert info2["lap"].max() == 0  # still not back where the wrong-way drive started


def test_cutting_across_the_infield_gives_no_progress():
    state = reset()
    final, _ = drive_expert(ENV, PARAMS, state, 200)
    before = float(final.race.progress[0])
    # teleport the car to a point a third of a lap further on
    xy, heading, _ = point_at(final.track, final.race.s + final.track.length / 3)
    jumped = final.replace(car=final.car.replace(x=xy[:, 0], y=xy[:, 1], yaw=heading))
    after, (info, _, _) = drive_expert(ENV, PARAMS, jumped, 1)
    # the projection follows the road the car left: far off it, the car is out, and nothing is credited
    assert bool(np.asarray(info["crashed"])[0, 0])
    assert abs(float(after.race.progress[0]) - before) < 3.0


@pytest.fixture(scope="module")
def pit_run():
    state = reset()
    # ask for a stop early in lap 1: it must wait for the pit section, then be served once
    final, (info, _, _) = drive_expert(ENV, PARAMS, state, 2600, box_from=100)
    return state, jax.tree_util.tree_map(np.asarray, info)


def test_pit_request_waits_for_the_section_and_adds_exactly_the_pit_time(pit_run):
    state, info = pit_run
    served = info["pit_served"][:, 0]
    assert served.sum() >= 1
    k = int(np.argmax(served))
    # the request was pending from step 100 until the stop, with no refill or clock jump before it
    assert info["box_pending"][100:k, 0].all()
    assert info["pit_stops"][k - 1, 0] == 0 and info["pit_stops"][k, 0] == 1
    clock_jump = info["race_time"][k, 0] - info["race_time"][k - 1, 0]
    np.testing.assert_allclose(clock_jump, PARAMS.race.pit_time + PARAMS.race.dt, atol=1e-3)
    # served in the pit section, near the box, with fuel and tires back to full
    assert info["fuel"][k, 0] == 1.0 and info["tire"][k, 0] == 1.0
    assert info["fuel"][k - 1, 0] < 1.0
    assert info["speed"][k, 0] <= PARAMS.race.pit_speed + 1e-4


def test_lap_with_a_stop_costs_pit_time_plus_the_lane(pit_run, three_laps):
    _, info = pit_run
    _, _, clean = three_laps
    with_stop = info["lap_time"][info["lap_completed"][:, 0], 0][0]
    without = clean["lap_time"][clean["lap_completed"][:, 0], 0][0]
    assert with_stop - without > PARAMS.race.pit_time
    assert with_stop - without < PARAMS.race.pit_time + 10.0


def test_empty_tank_stops_the_car():
    state = reset()
    state, _ = drive_expert(ENV, PARAMS, state, 300)
    assert float(state.car.speed[0]) > 15
    empty = state.replace(res=state.res.replace(fuel=jnp.zeros(1)))
    final, (info, _, done) = drive_expert(ENV, PARAMS, empty, 6000)  # a long coast-down
    info = jax.tree_util.tree_map(np.asarray, info)
    assert info["stalled"][-1, 0] and info["terminated"][-1]
    assert float(final.car.speed[0]) < PARAMS.race.stall_speed


def _cornering(tire):
    """Yaw rate after a second of full steering at 30 m/s, with the given tire level."""
    state = reset()
    state = state.replace(
        car=state.car.replace(speed=jnp.full(1, 30.0)),
        res=state.res.replace(tire=jnp.full(1, tire)),
    )
    final, (info, _, _) = drive_constant(ENV, PARAMS, state, jnp.array([[1.0, 0.3, 0.0, 0.0]]), 50)
    return float(final.car.yaw[0] - state.car.yaw[0]), float(np.asarray(info["speed"])[-1, 0])


def test_worn_tires_lower_the_cornering_limit():
    fresh_turn, _ = _cornering(1.0)
    worn_turn, _ = _cornering(0.1)
    assert worn_turn < 0.8 * fresh_turn


def test_speed_sensitive_steering_keeps_full_lock_at_a_multiple_of_the_grip():
    from jaxrace.sim.car import GRAVITY, CarParams, wheel_angle_limit

    fixed, sensitive = CarParams(), CarParams(steer_grip=1.5)
    speeds = jnp.array([2.0, 8.0, 20.0, 35.0, 50.0])
    np.testing.assert_allclose(wheel_angle_limit(speeds, fixed), fixed.max_steer)  # 0: today's fixed ratio
    angle = wheel_angle_limit(speeds, sensitive)
    assert np.all(np.diff(np.asarray(angle)) <= 0)
    np.testing.assert_allclose(angle[:2], sensitive.max_steer)  # full lock at low speed, as before
    fast = speeds[2:]
    lateral = fast**2 * jnp.tan(angle[2:]) / sensitive.wheelbase  # steady-arc demand at full lock
    np.testing.assert_allclose(lateral, 1.5 * sensitive.mu * GRAVITY, rtol=1e-5)


def test_speed_sensitive_steering_turns_a_fast_car_within_its_grip():
    # Half lock at 30 m/s: a fixed ratio asks ~5x the grip (the car understeers, no braking left); the
    # speed-sensitive ratio asks 0.75x, so the car turns and still brakes.
    def half_lock(steer_grip, brake):
        env = RaceEnv(EnvConfig(steer_grip=steer_grip))
        params = env.default_params()
        state = reset(env, params)
        state = state.replace(car=state.car.replace(speed=jnp.full(1, 30.0)))
        final, (info, _, _) = drive_constant(env, params, state, jnp.array([[0.5, 0.0, brake, 0.0]]), 10)
        return float(final.car.slide[0]), float(np.asarray(info["speed"])[-1, 0])

    assert half_lock(0.0, 0.0)[0] > 1.0 and half_lock(1.5, 0.0)[0] == 0.0  # coasting: within the grip
    assert half_lock(1.5, 1.0)[1] < half_lock(0.0, 1.0)[1] - 1.0  # braking in the turn: the brakes work


def test_slide_cost_charges_each_step_its_friction_demand_past_the_grip():
    # Full lock and full brakes at 30 m/s: the demand is past the circle. The reward with slide_cost differs
    # from the one without by exactly slide_cost * dt * slide, step by step; within the grip it costs nothing.
    env = RaceEnv(EnvConfig(steer_grip=1.5))

    def rewards(slide_cost, action):
        params = env.default_params(slide_cost=slide_cost)
        state = reset(env, params)
        state = state.replace(car=state.car.replace(speed=jnp.full(1, 30.0)))
        def body(state, _):
            _, state, reward, _, _ = env.step(KEY, state, jnp.array([action]), params)
            return state, (reward[0], state.car.slide[0])

        reward, slide = jax.jit(lambda s: jax.lax.scan(body, s, None, 10))(state)[1]
        return np.asarray(reward), np.asarray(slide)

    base, slide = rewards(0.0, [1.0, 0.0, 1.0, 0.0])
    costed, slide_again = rewards(3.0, [1.0, 0.0, 1.0, 0.0])
    assert np.all(slide > 0.5)
    np.testing.assert_array_equal(slide, slide_again)  # a reward term, not physics
    np.testing.assert_allclose(base - costed, 3.0 * PARAMS.race.dt * slide, rtol=1e-5, atol=1e-7)
    within, none = rewards(3.0, [0.2, 0.3, 0.0, 0.0])
    assert np.all(none == 0.0)
    np.testing.assert_allclose(within, rewards(0.0, [0.2, 0.3, 0.0, 0.0])[0], atol=1e-7)


def test_more_fuel_lowers_acceleration():
    # Above the traction limit the engine's power is what accelerates the car, so mass matters.
    def speed_gain(fuel):
        state = reset()
        state = state.replace(
            res=state.res.replace(fuel=jnp.full(1, fuel)), car=state.car.replace(speed=jnp.full(1, 25.0))
        )
        final, _ = drive_constant(ENV, PARAMS, state, jnp.array([[0.0, 1.0, 0.0, 0.0]]), 50)
        return float(final.car.speed[0]) - 25.0

    assert speed_gain(0.1) > speed_gain(1.0) * 1.05


def test_cars_never_overlap():
    env = RaceEnv(EnvConfig(num_cars=4))
    params = env.default_params()
    state = reset(env, params)
    profile = expert.speed_profile(state.track, params)

    @jax.jit
    def run(state):
        def body(state, key):
            action = expert.expert_action(state, params, profile)
            # aggressive drivers: random steering and the ones behind push harder
            noise = jax.random.uniform(key, (4,), minval=-0.6, maxval=0.6)
            action = action.at[:, 0].add(noise).at[:, 1].set(jnp.array([0.6, 0.8, 1.0, 1.0]))
            _, state, _, _, info = env.step(key, state, action, params)
            xy = jnp.stack([state.car.x, state.car.y], -1)
            d = jnp.linalg.norm(xy[:, None] - xy[None], axis=-1) + jnp.eye(4) * 1e3
            return state, (d.min(), info["contact"].any())

        return jax.lax.scan(body, state, jax.random.split(KEY, 600))

    _, (min_dist, contact) = run(state)
    assert bool(np.asarray(contact).any())  # the scenario really has contact
    assert float(np.asarray(min_dist).min()) >= 2 * env.config.car_radius - 1e-3


STEP = jax.jit(ENV.step)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    hnp.arrays(
        np.float32,
        (6, 4),
        elements=st.one_of(
            st.floats(allow_nan=True, allow_infinity=True, width=32),
            st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1e30, 0.0, 1.0]),
        ),
    )
)
def test_hostile_actions_keep_everything_finite(actions):
    state = reset()
    for a in actions:
        _, state, reward, done, info = STEP(KEY, state, jnp.asarray(a)[None], PARAMS)
        assert np.isfinite(np.asarray(reward)).all()
        for leaf in jax.tree_util.tree_leaves(state):
            arr = np.asarray(leaf)
            if np.issubdtype(arr.dtype, np.floating):
                assert np.isfinite(arr).all()
        for name in ("fuel", "tire"):
            v = np.asarray(info[name])
            assert ((v >= 0) & (v <= 1)).all()
        assert bool(np.asarray(info["invalid_action"])[0]) == (not np.isfinite(a).all())


def test_no_retrace_when_traced_params_change():
    state = reset()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(state, params):
        return ENV.step(KEY, state, jnp.array([[0.1, 1.0, 0.0, 1.0]]), params)

    step(state, PARAMS)
    changed = PARAMS.replace(
        car=PARAMS.car.replace(mu=1.1), race=PARAMS.race.replace(pit_time=20.0, num_laps=3),
        resources=PARAMS.resources.replace(wear_per_mj=0.05),
    )
    step(state, changed)  # would raise if it retraced


def test_wrong_action_shape_raises_clearly():
    state = reset()
    with pytest.raises(ValueError, match=r"action must have shape \(1, 4\)"):
        ENV.step(KEY, state, jnp.zeros((3,)), PARAMS)
    env2 = RaceEnv(EnvConfig(num_cars=2))
    with pytest.raises(ValueError, match=r"\(2, 4\)"):
        env2.step(KEY, reset(env2, env2.default_params()), jnp.zeros((4,)), env2.default_params())


@pytest.mark.parametrize(
    "group,field,value",
    [
        ("race", "pit_time", -1.0),
        ("race", "num_laps", 0),
        ("race", "dt", 0.0),
        ("car", "mu", -0.5),
        ("car", "steer_grip", -1.0),
        ("resources", "fuel_per_mj", -0.1),
        ("resources", "paper_fuel_rate_lo", 0.5),  # above hi
    ],
)
def test_invalid_params_raise_naming_the_field(group, field, value):
    params = EnvParams()
    bad = params.replace(**{group: dataclasses.replace(getattr(params, group), **{field: value})})
    with pytest.raises(ValueError, match=field):
        validate_params(bad)


def test_invalid_config_raises():
    with pytest.raises(ValueError, match="num_cars"):
        EnvConfig(num_cars=0)
    with pytest.raises(ValueError, match="resource_mode"):
        EnvConfig(resource_mode="magic")
    with pytest.raises(ValueError, match="steer_grip"):
        EnvConfig(steer_grip=-1.0)
    with pytest.raises(ValueError, match="num_laps"):
        ENV.default_params(num_laps=0)


def test_truncation_is_not_termination():
    params = PARAMS.replace(race=RaceParams(max_steps=50))
    state = reset(params=params)
    _, (info, _, done) = drive_expert(ENV, params, state, 50)
    assert bool(np.asarray(done)[-1]) and bool(np.asarray(info["truncated"])[-1])
    assert not np.asarray(info["terminated"]).any() and not np.asarray(done)[:-1].any()


def test_paper_mode_constant_rates_and_no_effect_on_the_car():
    env = RaceEnv(EnvConfig(resource_mode="paper"))
    res = PARAMS.resources.replace(paper_fuel_rate_lo=0.05, paper_fuel_rate_hi=0.05,
                                   paper_tire_rate_lo=0.02, paper_tire_rate_hi=0.02)
    params = PARAMS.replace(resources=res)
    state = reset(env, params)
    final, (info, _, _) = drive_expert(env, params, state, 500)
    fuel = np.asarray(info["fuel"])[:, 0]
    np.testing.assert_allclose(fuel[99], 1 - 0.05 * 100 * params.race.dt, atol=1e-5)
    np.testing.assert_allclose(np.asarray(info["tire"])[99, 0], 1 - 0.02 * 100 * params.race.dt, atol=1e-5)
    # levels have no effect on the car: the same drive with nearly empty resources is identical
    low = state.replace(res=state.res.replace(fuel=jnp.full(1, 0.3), tire=jnp.full(1, 0.3)))
    action = jnp.array([[0.3, 1.0, 0.0, 0.0]])
    a, _ = drive_constant(env, params, state, action, 200)
    b, _ = drive_constant(env, params, low, action, 200)
    np.testing.assert_allclose(np.asarray(a.car.x), np.asarray(b.car.x), atol=1e-4)
    # rates drawn per car from U(lo, hi) by default
    env2 = RaceEnv(EnvConfig(num_cars=3, resource_mode="paper"))
    rates = np.asarray(reset(env2, env2.default_params()).res.fuel_rate)
    assert ((rates >= 0.02) & (rates <= 0.1)).all() and len(set(rates.tolist())) == 3


def test_track_pool_resets_draw_stored_tracks():
    params = ENV.with_track_pool(PARAMS, jax.random.PRNGKey(11), 4)
    states = jax.jit(jax.vmap(ENV.reset, (0, None)))(jax.random.split(KEY, 16), params)[1]
    ids = np.asarray(states.track_id)
    assert set(ids.tolist()) <= {0, 1, 2, 3} and len(set(ids.tolist())) > 1
    for i, tid in enumerate(ids):
        np.testing.assert_array_equal(np.asarray(states.track.xy[i]), np.asarray(params.tracks.xy[tid]))
