"""Wrappers: action repeat keeps one-step events and stops at the end; auto-reset starts a new episode."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.sim import expert
from jaxrace.sim.env import EnvConfig, RaceEnv
from jaxrace.sim.wrappers import ActionRepeat, AutoReset, RandomStart

ENV = RaceEnv(EnvConfig())
KEY = jax.random.PRNGKey(0)


def test_action_repeat_sums_rewards_and_keeps_lap_events():
    params = ENV.default_params()
    _, state = ENV.reset(KEY, params)
    profile = expert.speed_profile(state.track, params)
    rep = ActionRepeat(ENV, 4)

    @jax.jit
    def run(state):
        def body(state, _):
            a = expert.expert_action(state, params, profile)
            _, s4, r4, d4, i4 = rep.step(KEY, state, a, params)
            # the same four steps one at a time
            s1, r1 = state, 0.0
            for _ in range(4):
                _, s1, r, _, i1 = ENV.step(KEY, s1, a, params)
                r1 = r1 + r
            return s4, (r4, r1, i4["lap_completed"], s4.race.progress - s1.race.progress)

        return jax.lax.scan(body, state, None, 600)  # 2400 steps: at least one lap

    _, (r4, r1, laps, gap) = run(state)
    np.testing.assert_allclose(np.asarray(r4), np.asarray(r1), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(gap), 0.0, atol=1e-4)
    assert int(np.asarray(laps).sum()) >= 1


def test_action_repeat_does_nothing_after_the_end():
    params = ENV.default_params(max_steps=6)
    _, state = ENV.reset(KEY, params)
    rep = ActionRepeat(ENV, 4)
    a = jnp.array([[0.0, 1.0, 0.0, 0.0]])
    _, state, _, done, _ = rep.step(KEY, state, a, params)
    assert not bool(done) and int(state.step) == 4
    _, state, _, done, info = rep.step(KEY, state, a, params)
    assert bool(done) and bool(info["truncated"]) and int(state.step) == 6


def test_auto_reset_starts_a_new_episode_and_reports_the_final_observation():
    params = ENV.default_params(max_steps=3)
    env = AutoReset(ENV)
    obs, state = env.reset(KEY, params)
    a = jnp.array([[0.0, 1.0, 0.0, 0.0]])
    for t in range(3):
        obs, state, _, done, info = env.step(jax.random.fold_in(KEY, t), state, a, params)
    assert bool(done) and int(state.step) == 0  # already the next episode
    assert float(info["final_obs"].features[0, 0]) > 0  # the finished episode's last speed feature
    assert float(obs.features[0, 0]) == 0.0  # the new episode starts at rest


def test_random_start_puts_the_car_anywhere_on_the_lap_at_a_speed_it_can_drive():
    env = RaceEnv(EnvConfig(num_cars=1))
    params = env.with_track_pool(env.default_params(num_laps=1), KEY, 2)
    starts = RandomStart(env, share=1.0)
    keys = jax.random.split(KEY, 16)
    _, state = jax.jit(jax.vmap(starts.reset, (0, None)))(keys, params)
    s, progress, speed = (np.asarray(x[:, 0]) for x in (state.race.s, state.race.progress, state.car.speed))
    length = np.asarray(state.track.length)
    assert np.ptp(s) > 0.3 * length.mean() and np.all(speed > 0)  # spread over the lap, already moving
    np.testing.assert_allclose(progress, s - length, atol=0.5)  # as far behind the line as it is from it
    assert np.all(np.abs(np.asarray(state.race.lateral[:, 0])) <= 2.0 + 1e-3)

    def drive(state):  # the expert from there: the first crossing starts lap 1, and it finishes its lap
        profile = expert.speed_profile(state.track, params)

        def body(state, _):
            _, state, _, _, info = env.step(KEY, state, expert.expert_action(state, params, profile), params)
            return state, info["crashed"][0]

        return jax.lax.scan(body, state, None, 4000)

    final, crashed = jax.jit(jax.vmap(drive))(state)
    assert not np.asarray(crashed).any() and np.all(np.asarray(final.race.finished[:, 0]))
    # share 0: every car on the grid, standing
    grid = jax.vmap(RandomStart(env, share=0.0).reset, (0, None))(keys, params)[1]
    np.testing.assert_array_equal(np.asarray(grid.race.progress), 0.0)
    np.testing.assert_array_equal(np.asarray(grid.car.speed), 0.0)


def test_random_levels_can_draw_the_compound_too_and_leave_the_levels_as_they_were():
    from jaxrace.sim.resources import COMPOUNDS
    from jaxrace.sim.wrappers import RandomLevels

    env = ENV
    params = env.with_track_pool(env.default_params(), KEY, 2)  # resets gather a stored track: cheap
    keys = jax.random.split(jax.random.PRNGKey(0), 300)
    draw = jax.jit(lambda compounds: jax.vmap(lambda k: RandomLevels(env, compounds=compounds).reset(k, params)[1]
                                              .res)(keys), static_argnums=0)
    drawn, plain = draw(True), draw(False)
    counts = np.bincount(np.asarray(drawn.compound[:, 0]), minlength=len(COMPOUNDS))
    assert np.all(counts > 70) and np.all(np.asarray(plain.compound) == 1)  # every set; else the medium
    np.testing.assert_array_equal(np.asarray(drawn.fuel), np.asarray(plain.fuel))
    np.testing.assert_array_equal(np.asarray(drawn.tire), np.asarray(plain.tire))
