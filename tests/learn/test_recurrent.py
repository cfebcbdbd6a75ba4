"""Recurrent probes for the driver's machinery (ResetLSTM + recurrent PPO over whole sequences).

Cue probe: a cue (+-1) is shown only at an episode's first step; the reward, at the episode's last step, is
action * cue. Only memory across steps earns it. Leak probe: the cue for an episode's first-step reward is
shown at the *previous* episode's last step, across the reset. With the carry reset on done nothing can be
learned; with resets switched off the same learner exploits the leak, which shows the probe can tell.
"""

import flax.linen as nn
import jax
import jax.numpy as jnp
import pytest
from flax.training.train_state import TrainState

from jaxrace.learn import ppo
from jaxrace.learn.distributions import squashed_gaussian
from jaxrace.learn.networks import ResetLSTM

EPISODE = 4
NUM_ENVS, NUM_STEPS, HIDDEN = 64, 16, 32
CONFIG = ppo.PPOConfig(learning_rate=3e-3, anneal_lr=False, num_epochs=4, num_minibatches=4, ent_coef=0.0,
                       gamma=0.9)


class ProbeNet(nn.Module):
    @nn.compact
    def __call__(self, carry, obs, resets):
        carry, h = ResetLSTM(HIDDEN)(carry, (nn.Dense(HIDDEN)(obs), resets))
        mean = nn.Dense(1)(h)
        value = nn.Dense(1)(h)[..., 0]
        log_std = self.param("log_std", nn.initializers.constant(-0.5), (1,))
        return carry, mean, log_std, value


def cue_probe(step, cue, prev_cue):
    """(obs, rewarded cue) at within-episode step `step`."""
    first, last = step == 0, step == EPISODE - 1
    obs = jnp.stack([jnp.where(first, cue, 0.0), jnp.broadcast_to(last, cue.shape).astype(jnp.float32)], -1)
    return obs, jnp.where(last, cue, 0.0)


def leak_probe(step, cue, prev_cue):
    first, last = step == 0, step == EPISODE - 1
    flag = jnp.broadcast_to(first, cue.shape).astype(jnp.float32)
    obs = jnp.stack([jnp.where(last, cue, 0.0), flag], -1)  # shows the *next* episode's cue
    return obs, jnp.where(first, prev_cue, 0.0)


def train_probe(probe, use_resets: bool, updates: int = 120, seed: int = 0) -> float:
    """Mean reward per episode of the learned policy's mode (cue-matching earns 1, chance 0)."""
    net = ProbeNet()
    key = jax.random.PRNGKey(seed)
    carry0 = ResetLSTM.initial_carry(NUM_ENVS, HIDDEN)
    params = net.init(key, carry0, jnp.zeros((1, NUM_ENVS, 2)), jnp.zeros((1, NUM_ENVS), bool))
    state = TrainState.create(apply_fn=None, params=params, tx=ppo.make_optimizer(CONFIG))

    def env_step(t, cues, prev_cues):
        return probe(t % EPISODE, cues, prev_cues)

    def rollout(state, carry, t0, cues, prev_cues, key, greedy=False):
        def body(c, _):
            carry, t, cues, prev_cues, key = c
            key, k_act, k_cue = jax.random.split(key, 3)
            obs, rewarded = env_step(t, cues, prev_cues)
            reset = (t % EPISODE == 0) & use_resets
            reset = jnp.broadcast_to(reset, (NUM_ENVS,))
            carry, mean, log_std, value = net.apply(state.params, carry, obs[None], reset[None])
            dist = squashed_gaussian(mean[0], log_std)
            action, log_prob = dist.sample_and_log_prob(k_act)
            action = dist.mode() if greedy else action
            reward = action[:, 0] * rewarded
            done = jnp.broadcast_to(t % EPISODE == EPISODE - 1, (NUM_ENVS,))
            new_cues = jax.random.choice(k_cue, jnp.array([-1.0, 1.0]), (NUM_ENVS,))
            prev_cues = jnp.where(done, cues, prev_cues)
            cues = jnp.where(done, new_cues, cues)
            out = dict(obs=obs, reset=reset, action=action, log_prob=log_prob, value=value[0], reward=reward,
                       done=done)
            return (carry, t + 1, cues, prev_cues, key), out

        return jax.lax.scan(body, (carry, t0, cues, prev_cues, key), None, NUM_STEPS)

    def loss_fn(params, mb):
        _, mean, log_std, value = net.apply(params, (mb["h0"][0], mb["c0"][0]), mb["obs"], mb["reset"])
        dist = squashed_gaussian(mean, log_std)
        return ppo.ppo_loss(dist.log_prob(mb["action"]), mb["log_prob"], mb["adv"], value, mb["value"],
                            mb["returns"], dist.entropy(), CONFIG)

    def one_update(c, _):
        state, carry, t, cues, prev_cues, key = c
        key, k_roll, k_upd = jax.random.split(key, 3)
        (carry1, t1, cues1, prev1, _), traj = rollout(state, carry, t, cues, prev_cues, k_roll)
        obs_next, _ = env_step(t1, cues1, prev1)
        _, _, _, last_value = net.apply(state.params, carry1, obs_next[None],
                                        jnp.broadcast_to((t1 % EPISODE == 0) & use_resets, (1, NUM_ENVS)))
        no_trunc = jnp.zeros_like(traj["done"])
        next_values = ppo.bootstrap_values(traj["value"], last_value[0])
        adv, returns = ppo.gae(traj["reward"], traj["value"], next_values, traj["done"], no_trunc,
                               gamma=CONFIG.gamma, lam=CONFIG.gae_lambda)
        batch = {**traj, "adv": adv, "returns": returns, "h0": carry[0][None], "c0": carry[1][None]}
        state, _ = ppo.update(state, batch, k_upd, loss_fn, CONFIG)
        return (state, carry1, t1, cues1, prev1, key), None

    cues = jax.random.choice(key, jnp.array([-1.0, 1.0]), (NUM_ENVS,))

    @jax.jit
    def run(state, key):
        c, _ = jax.lax.scan(one_update, (state, carry0, jnp.int32(0), cues, -cues, key), None, updates)
        state, carry, t, cues_, prev, key = c
        _, traj = rollout(state, carry, t, cues_, prev, key, greedy=True)
        return traj["reward"].sum() / traj["done"].sum()

    return float(run(state, key))


def test_memory_across_steps_is_learned():
    assert train_probe(cue_probe, use_resets=True) > 0.8


@pytest.mark.parametrize("use_resets,learns", [(True, False), (False, True)])
def test_memory_across_a_reset_does_not_help(use_resets, learns):
    score = train_probe(leak_probe, use_resets=use_resets)
    if learns:
        assert score > 0.8  # the leak is exploitable when the carry survives the reset ...
    else:
        assert abs(score) < 0.25  # ... and resetting it on done removes it
