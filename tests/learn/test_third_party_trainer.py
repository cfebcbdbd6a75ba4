"""A PureJaxRL-shaped PPO (tests/learn/purejaxrl_ppo.py, no jaxrace.learn code) learns on the registered ids:
on Stint-v0 its return climbs most of the way from a random strategy's to the expectimax optimum's, and on
RaceFeatures-v0 a feature-vector MLP learns to get the car round a lap of tracks it did not train on."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrace
from jaxrace.sim import stint_references

sys.path.insert(0, str(Path(__file__).parent))
from purejaxrl_ppo import make_train  # noqa: E402


def test_ppo_on_stint_v0_approaches_the_expectimax_return():
    env, params = jaxrace.make("Stint-v0")
    optimum = stint_references.expectimax(params, env.config)
    # gamma = 1: the return is -(T_total - race_laps * base_lap_s) / reward_scale_s (sim.stints)
    best = -(float(optimum.value) - env.config.race_laps * float(params.base_lap_s)) / env.config.reward_scale_s
    train, _ = make_train(env, num_envs=128, num_steps=26, updates=120, lr=1e-3, gamma=1.0, ent=0.01)
    _, returns = jax.jit(train)(jax.random.PRNGKey(0))
    returns = np.asarray(returns)
    start, end = returns[0], np.nanmean(returns[-10:])
    closed = (end - start) / (best - start)
    print(f"Stint-v0: return {start:.2f} (first update) -> {end:.2f} (last 10), expectimax {best:.2f}: "
          f"{closed:.0%} of the gap closed")
    assert end <= best + 0.5  # no policy beats the optimum in expectation (0.5: sampling noise of the races)
    assert closed >= 0.85


@pytest.mark.slow
def test_ppo_on_race_features_v0_gets_round_a_lap_of_unseen_tracks():
    env, _ = jaxrace.make("RaceFeatures-v0", num_laps=1, max_steps=4000)
    unseen, unseen_params = jaxrace.make("RaceFeatures-v0", num_laps=1, max_steps=4000, pool_seed=1)

    def to_env(a):  # steer, throttle, brake from the Gaussian, clipped; never ask for a stop
        return jnp.concatenate([jnp.clip(a[..., :3], jnp.array([-1.0, 0.0, 0.0]), 1.0), jnp.zeros_like(a[..., :1])],
                               axis=-1)

    train, net = make_train(env, num_envs=128, num_steps=32, updates=1000, lr=1e-3, gamma=0.99, ent=0.0,
                            to_env=to_env)
    policy_params, returns = jax.jit(train)(jax.random.PRNGKey(0))

    def greedy_race(key):
        obs, state = unseen.reset(key, unseen_params)

        def decide(carry, k):
            obs, state, laps, running = carry
            pi, _ = net.apply(policy_params, obs)
            obs, state, _, terminated, truncated, info = unseen.step(k, state, to_env(pi.mode()), unseen_params)
            laps = laps + (info["lap_completed"] & running)
            return (obs, state, laps, running & ~(terminated | truncated)), None

        (_, _, laps, _), _ = jax.lax.scan(decide, (obs, state, 0, True), jax.random.split(key, 1000))
        return laps

    laps = np.asarray(jax.jit(jax.vmap(greedy_race))(jax.random.split(jax.random.PRNGKey(9), 32)))
    returns = np.asarray(returns)
    print(f"RaceFeatures-v0: {laps.mean():.0%} of 32 greedy races on unseen tracks complete the lap; return "
          f"{np.nanmean(returns[:20]):.1f} (first 20 updates) -> {np.nanmean(returns[-20:]):.1f} (last 20)")
    assert laps.mean() >= 0.75
