"""Wrappers: action repeat keeps one-step events and stops at the end; auto-reset starts a new episode."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.sim import expert
from jaxrace.sim.env import EnvConfig, RaceEnv
from jaxrace.sim.wrappers import ActionRepeat, AutoReset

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
