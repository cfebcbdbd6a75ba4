"""A PPO trainer shaped as PureJaxRL's (written here, sharing no code with jaxrace.learn): what a third-party
JAX trainer does with a registered id. `env.reset`/`env.step` vmapped over envs inside `lax.scan`, called with
`params=None`; the step's own auto-reset; GAE; clipped surrogate; one jitted `train(key)`."""

from __future__ import annotations

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState


class ActorCritic(nn.Module):
    action_dim: int
    discrete: bool
    hidden: int = 64

    @nn.compact
    def __call__(self, x):
        init = nn.initializers.orthogonal(np.sqrt(2))
        a = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(x))
        a = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(a))
        head = nn.Dense(self.action_dim, kernel_init=nn.initializers.orthogonal(0.01))(a)
        if self.discrete:
            pi = distrax.Categorical(logits=head)
        else:
            log_std = self.param("log_std", nn.initializers.constant(-0.5), (self.action_dim,))
            pi = distrax.MultivariateNormalDiag(head, jnp.exp(log_std))
        c = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(x))
        c = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(c))
        return pi, nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(c)[..., 0]


def make_train(env, *, num_envs=64, num_steps=32, updates=50, epochs=4, minibatches=4, lr=3e-4, gamma=0.99,
               lam=0.95, clip=0.2, ent=0.01, vf=0.5, obs_scale=1.0, to_env=lambda a: a):
    """train(key) -> (final params, per-update mean return of the episodes that ended in it (NaN: none))."""
    space = env.action_space()
    discrete = hasattr(space, "n")
    net = ActorCritic(space.n if discrete else space.shape[0], discrete)
    batch = num_envs * num_steps

    def train(key):
        key, k_init, k_reset = jax.random.split(key, 3)
        obs_dim = env.observation_space().shape[0]
        params = net.init(k_init, jnp.zeros((obs_dim,)))
        tx = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(lr, eps=1e-5))
        state = TrainState.create(apply_fn=net.apply, params=params, tx=tx)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))
        running = jnp.zeros((num_envs,))

        def update(carry, _):
            state, env_state, obs, running, key = carry

            def rollout(c, _):
                env_state, obs, running, key = c
                key, k_act, k_step = jax.random.split(key, 3)
                pi, value = net.apply(state.params, obs * obs_scale)
                action = pi.sample(seed=k_act)
                obs2, env_state, reward, terminated, truncated, info = jax.vmap(env.step)(
                    jax.random.split(k_step, num_envs), env_state, to_env(action))
                done = terminated | truncated
                # a truncated episode bootstraps from its real last observation
                _, last_value = net.apply(state.params, info["final_observation"] * obs_scale)
                reward_boot = reward + gamma * last_value * (truncated & ~terminated)
                running2 = running + reward
                ended = jnp.where(done, running2, jnp.nan)
                transition = (obs, action, pi.log_prob(action), value, reward_boot, done, ended)
                return (env_state, obs2, jnp.where(done, 0.0, running2), key), transition

            (env_state, obs, running, key), traj = jax.lax.scan(rollout, (env_state, obs, running, key), None,
                                                                num_steps)
            t_obs, t_act, t_logp, t_val, t_rew, t_done, t_ended = traj
            _, last_val = net.apply(state.params, obs * obs_scale)

            def gae(c, x):
                adv, next_val = c
                done, value, reward = x
                delta = reward + gamma * next_val * (1 - done) - value
                adv = delta + gamma * lam * (1 - done) * adv
                return (adv, value), adv

            _, adv = jax.lax.scan(gae, (jnp.zeros_like(last_val), last_val), (t_done, t_val, t_rew), reverse=True)
            targets = adv + t_val

            def epoch(c, _):
                state, key = c
                key, k_perm = jax.random.split(key)
                flat = jax.tree_util.tree_map(lambda x: x.reshape((batch,) + x.shape[2:]),
                                              (t_obs, t_act, t_logp, adv, targets))
                perm = jax.random.permutation(k_perm, batch)
                mbs = jax.tree_util.tree_map(lambda x: x[perm].reshape((minibatches, -1) + x.shape[1:]), flat)

                def minibatch(state, mb):
                    o, a, logp_old, advantage, target = mb

                    def loss(p):
                        pi, value = net.apply(p, o * obs_scale)
                        ratio = jnp.exp(pi.log_prob(a) - logp_old)
                        advantage_n = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
                        surrogate = jnp.minimum(ratio * advantage_n,
                                                jnp.clip(ratio, 1 - clip, 1 + clip) * advantage_n)
                        return -surrogate.mean() + vf * ((value - target) ** 2).mean() - ent * pi.entropy().mean()

                    return state.apply_gradients(grads=jax.grad(loss)(state.params)), None

                state, _ = jax.lax.scan(minibatch, state, mbs)
                return (state, key), None

            (state, key), _ = jax.lax.scan(epoch, (state, key), None, epochs)
            return (state, env_state, obs, running, key), jnp.nanmean(t_ended)

        (state, *_), returns = jax.lax.scan(update, (state, env_state, obs, running, key), None, updates)
        return state.params, returns

    return train, net
