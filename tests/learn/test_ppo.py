"""PPO core: GAE against a plain loop, and probe environments that prove the strategist's real trainer."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from flax.training.train_state import TrainState

from jaxrace.learn import ppo
from jaxrace.learn.distributions import categorical, squashed_gaussian
from jaxrace.learn.networks import PitMLP
from jaxrace.learn.pit import PitTrainConfig, make_train


# ------------------------------------------------------------------------------------------------- GAE
def gae_reference(rewards, values, next_values, terminated, truncated, discount, lam):
    """Textbook backward loop, one env at a time."""
    T, B = rewards.shape
    advantages = np.zeros((T, B))
    for b in range(B):
        running = 0.0
        for t in reversed(range(T)):
            bootstrap = 0.0 if terminated[t, b] else discount[t, b] * next_values[t, b]
            delta = rewards[t, b] + bootstrap - values[t, b]
            if terminated[t, b] or truncated[t, b]:
                running = 0.0  # the next step belongs to another episode
            running = delta + discount[t, b] * lam * running
            advantages[t, b] = running
    return advantages


def _random_rollout(seed, T=13, B=5):
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(T, B))
    values = rng.normal(size=(T, B))
    last_value = rng.normal(size=B)
    final_values = rng.normal(size=(T, B))  # V of the true pre-reset observation
    ends = rng.random((T, B))
    terminated = ends < 0.15
    truncated = (ends >= 0.15) & (ends < 0.3)
    return rewards, values, last_value, final_values, terminated, truncated


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gae_matches_reference_with_terminations_and_truncations(seed):
    rewards, values, last_value, final_values, terminated, truncated = _random_rollout(seed)
    assert terminated.any() and truncated.any()
    next_values = np.concatenate([values[1:], last_value[None]])
    next_values = np.where(truncated, final_values, next_values)
    expected = gae_reference(rewards, values, next_values, terminated, truncated, np.full_like(rewards, 0.97), 0.9)

    got_next = ppo.bootstrap_values(jnp.asarray(values), jnp.asarray(last_value), jnp.asarray(truncated),
                                    jnp.asarray(final_values))
    np.testing.assert_allclose(got_next, next_values, rtol=1e-6)
    advantages, returns = ppo.gae(jnp.asarray(rewards), jnp.asarray(values), got_next, jnp.asarray(terminated),
                                  jnp.asarray(truncated), gamma=0.97, lam=0.9)
    np.testing.assert_allclose(advantages, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(returns, expected + values, rtol=1e-5, atol=1e-5)


def test_gae_per_step_discount_replaces_gamma():
    rewards, values, last_value, _, terminated, truncated = _random_rollout(3)
    discount = 0.99 ** np.random.default_rng(3).integers(1, 6, size=rewards.shape)  # macro actions of k steps
    next_values = np.concatenate([values[1:], last_value[None]])
    expected = gae_reference(rewards, values, next_values, terminated, truncated, discount, 0.95)
    advantages, _ = ppo.gae(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(next_values),
                            jnp.asarray(terminated), jnp.asarray(truncated), gamma=0.5, lam=0.95,
                            discount=jnp.asarray(discount))
    np.testing.assert_allclose(advantages, expected, rtol=1e-5, atol=1e-5)


def test_truncation_bootstraps_and_termination_does_not():
    one = jnp.ones((1, 1))
    zero = jnp.zeros((1, 1), bool)
    common = dict(rewards=one, values=jnp.zeros((1, 1)), next_values=10 * one)
    adv_trunc, _ = ppo.gae(**common, terminated=zero, truncated=~zero, gamma=0.9, lam=0.95)
    adv_term, _ = ppo.gae(**common, terminated=~zero, truncated=zero, gamma=0.9, lam=0.95)
    assert float(adv_trunc[0, 0]) == pytest.approx(1 + 0.9 * 10)
    assert float(adv_term[0, 0]) == pytest.approx(1.0)


def test_update_keeps_sequences_whole():
    """Each minibatch the loss sees is a set of whole env columns (all T steps of the same envs)."""
    T, B = 6, 8
    config = ppo.PPOConfig(num_epochs=2, num_minibatches=4, anneal_lr=False)
    batch = {"env_id": jnp.broadcast_to(jnp.arange(B, dtype=jnp.float32), (T, B)),
             "time": jnp.broadcast_to(jnp.arange(T, dtype=jnp.float32)[:, None], (T, B))}
    params = {"w": jnp.zeros(())}
    state = TrainState.create(apply_fn=None, params=params, tx=ppo.make_optimizer(config))

    def loss_fn(params, minibatch):
        env_ids, times = minibatch["env_id"], minibatch["time"]
        whole = jnp.all(env_ids == env_ids[0:1]) & jnp.all(times == jnp.arange(T)[:, None])
        return jnp.square(params["w"]), {"whole": whole.astype(jnp.float32), "width": jnp.float32(env_ids.shape[1])}

    _, metrics = jax.jit(lambda s, b, k: ppo.update(s, b, k, loss_fn, config))(state, batch, jax.random.PRNGKey(0))
    assert float(metrics["whole"]) == 1.0
    assert float(metrics["width"]) == B // 4


def test_stratified_minibatches_take_an_equal_share_of_every_block():
    """shuffle_blocks K: every minibatch holds B/(K M) whole envs of each contiguous block, each env once an
    epoch, and the order differs between epochs."""
    T, B, K, M = 3, 16, 2, 4
    config = ppo.PPOConfig(num_epochs=2, num_minibatches=M, anneal_lr=False, shuffle_blocks=K)
    batch = {"env_id": jnp.broadcast_to(jnp.arange(B), (T, B))}
    state = TrainState.create(apply_fn=None, params={"w": jnp.zeros(())}, tx=ppo.make_optimizer(config))

    def loss_fn(params, minibatch):
        ids = minibatch["env_id"]
        block = ids[0] // (B // K)
        return jnp.square(params["w"]), {
            "per_block": jnp.stack([jnp.sum(block == k) for k in range(K)]).astype(jnp.float32),
            # averaged over the M steps of the epochs: 1/M per env iff each env is in one minibatch an epoch
            "count": jax.nn.one_hot(ids[0], B).sum(0),
            "whole": jnp.all(ids == ids[0:1]).astype(jnp.float32),
            "first": ids[0, 0].astype(jnp.float32),
        }

    run = jax.jit(lambda s, k, c: ppo.update(s, batch, k, loss_fn, c), static_argnums=2)
    _, metrics = run(state, jax.random.PRNGKey(0), config)
    np.testing.assert_array_equal(metrics["per_block"], [B // (K * M)] * K)
    np.testing.assert_allclose(metrics["count"], np.full(B, 1 / M))
    assert float(metrics["whole"]) == 1.0
    one_epoch = dataclasses.replace(config, num_epochs=1)
    firsts = {float(run(state, jax.random.PRNGKey(k), one_epoch)[1]["first"]) for k in range(6)}
    assert len(firsts) > 1  # the shuffle depends on the key
    with pytest.raises(ValueError, match="shuffle blocks"):
        ppo.update(state, {"env_id": jnp.zeros((T, 12))}, jax.random.PRNGKey(0), loss_fn, config)


def test_distributions_log_prob_and_entropy():
    dist = categorical(jnp.log(jnp.array([[0.25, 0.75]])))
    np.testing.assert_allclose(dist.log_prob(jnp.array([1])), np.log([0.75]), rtol=1e-6)
    assert int(dist.mode()[0]) == 1
    gauss = squashed_gaussian(jnp.zeros((1000, 2)), jnp.full((2,), -0.5))
    actions, log_prob = gauss.sample_and_log_prob(jax.random.PRNGKey(0))
    assert np.all(np.abs(actions) < 1)
    np.testing.assert_allclose(gauss.log_prob(actions), log_prob, rtol=1e-3, atol=1e-3)
    assert np.all(np.isfinite(gauss.log_prob(jnp.ones((1000, 2)))))  # the clip at the edge
    assert gauss.entropy().shape == (1000,)


# ---------------------------------------------------------------------------------------------- probes
# The strategist's real trainer (jaxrace.learn.pit) on probe envs with the strategy env's API: each probe has
# one right answer, which a correct learner finds and a broken one (bootstrap, credit, sampling) does not.
@struct.dataclass
class ProbeParams:
    """obs = one-hot context; reward = reward[context, action].

    random_context: draw the context each episode/step (else it is always 0). terminal: every step ends the
    episode (a bandit); otherwise the episode runs on and is truncated every TRUNCATE_EVERY steps.
    delayed: 3-step episodes; the context shows at the first step only, and the reward for the *first* action
    comes at the last step (a reward to reach: credit must flow back through GAE).
    """

    reward: jax.Array  # (2 contexts, 2 actions)
    random_context: jax.Array  # bool
    terminal: jax.Array  # bool
    delayed: jax.Array = False


@struct.dataclass
class ProbeState:
    context: jax.Array
    clock: jax.Array  # steps since the episode began
    first_action: jax.Array


@struct.dataclass
class ProbeRace:
    t_total: jax.Array
    dnf: jax.Array


class ProbeEnv:
    obs_dim = 2
    truncates = True
    delay = 3

    def default_params(self):
        return ProbeParams(jnp.ones((2, 2)), jnp.asarray(False), jnp.asarray(False))

    def _context(self, key, params):
        return jnp.where(params.random_context, jax.random.bernoulli(key, 0.5), False).astype(jnp.int32)

    def observe(self, state, params):
        shown = ~params.delayed | (state.clock == 0)
        return jnp.where(shown, jax.nn.one_hot(state.context, 2), 0.0)

    def reset(self, key, params):
        state = ProbeState(self._context(key, params), jnp.asarray(0), jnp.asarray(0))
        return self.observe(state, params), state

    def step(self, key, state, action, params):
        clock = state.clock + 1
        first = jnp.where(state.clock == 0, action, state.first_action)
        immediate = params.reward[state.context, action]
        delayed = jnp.where(clock == self.delay, params.reward[state.context, first], 0.0)
        reward = jnp.where(params.delayed, delayed, immediate)
        terminated = jnp.where(params.delayed, clock == self.delay, params.terminal)
        truncated = ~terminated & ~params.delayed & (clock % TRUNCATE_EVERY == 0)
        context = jnp.where(params.delayed, state.context, self._context(key, params))
        state = ProbeState(context, clock, first)
        info = {"terminated": terminated, "truncated": truncated, "race_time": jnp.zeros(())}
        return self.observe(state, params), state, reward, terminated | truncated, info

    def race(self, policy, params):
        return ProbeRace(-params.reward[0, policy(jax.nn.one_hot(0, 2))], jnp.asarray(False))


TRUNCATE_EVERY = 5
GAMMA = 0.8
CONFIG = ppo.PPOConfig(learning_rate=3e-3, anneal_lr=False, gamma=GAMMA, gae_lambda=0.95, ent_coef=0.0,
                       num_epochs=4, num_minibatches=4)
PROBE = PitTrainConfig(num_envs=64, num_steps=10, num_updates=100, hidden=(16,), ppo=CONFIG)


@pytest.fixture(scope="module")
def train_probe():
    """(key, probe params) -> (action probabilities, values) at the two one-hot observations, after training.
    One compiled trainer for every probe: the probe's params are traced."""
    train = make_train(PROBE, env=ProbeEnv())

    def run(key, params):
        runner, _ = train(key, params)
        logits, values = PitMLP(hidden=PROBE.hidden).apply(runner.train_state.params, jnp.eye(2))
        return jax.nn.softmax(logits), values

    return jax.jit(run)


def probe(reward, random_context=False, terminal=False, delayed=False):
    return ProbeParams(jnp.asarray(reward, jnp.float32), jnp.asarray(random_context), jnp.asarray(terminal),
                       jnp.asarray(delayed))


def test_probe_constant_reward_value_is_discounted_sum(train_probe):
    # Continuing env with time-limit truncations: only a correct truncation bootstrap reaches r / (1 - gamma).
    _, values = train_probe(jax.random.PRNGKey(0), probe(jnp.ones((2, 2))))
    assert float(values[0]) == pytest.approx(1.0 / (1.0 - GAMMA), rel=0.05)


def test_probe_bandit_picks_the_better_arm(train_probe):
    probs, values = train_probe(jax.random.PRNGKey(1), probe([[0.0, 1.0], [0.0, 1.0]], terminal=True))
    assert float(probs[0, 1]) > 0.95
    assert float(values[0]) == pytest.approx(1.0, abs=0.1)


def test_probe_observation_decides_the_best_action(train_probe):
    probs, _ = train_probe(jax.random.PRNGKey(2), probe(jnp.eye(2), random_context=True, terminal=True))
    assert float(probs[0, 0]) > 0.95 and float(probs[1, 1]) > 0.95


def test_probe_delayed_reward_reaches_the_first_decision(train_probe):
    probs, values = train_probe(jax.random.PRNGKey(3), probe(jnp.eye(2), random_context=True, delayed=True))
    assert float(probs[0, 0]) > 0.9 and float(probs[1, 1]) > 0.9
    assert float(values[0]) == pytest.approx(GAMMA ** 2, abs=0.15)  # the reward two steps ahead, discounted


def test_config_is_hashable():
    assert hash(CONFIG) == hash(dataclasses.replace(CONFIG))
