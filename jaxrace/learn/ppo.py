"""PPO core shared by both layers: GAE, the clipped loss, and the epochs x minibatches update.

Layout convention: rollout arrays are time-major, (T, B, ...). Minibatches split the env axis B only, so a
minibatch is a set of whole length-T sequences and a recurrent caller can replay them from stored carries.
A feed-forward caller that wants sample-level shuffling reshapes its batch to (1, T*B, ...) first.
The loss is the caller's: it maps (params, minibatch) to (scalar, metrics), typically by running its network
and handing the pieces to `ppo_loss`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState
from jax.flatten_util import ravel_pytree

from jaxrace.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Static PPO hyperparameters (hashable: safe to close over in jit)."""

    learning_rate: float = 3e-4  # Adam's step size
    anneal_lr: bool = True  # linear decay to 0 over the run
    gamma: float = 0.99  # the discount per step
    gae_lambda: float = 0.95  # GAE's lambda
    clip_eps: float = 0.2  # the surrogate's clip on the probability ratio
    clip_value: bool = False  # clip the value update to +-clip_eps around the rollout's value
    vf_coef: float = 0.5  # the value loss's weight
    ent_coef: float = 0.01  # the entropy bonus's weight
    max_grad_norm: float = 0.5  # the global gradient-norm clip
    num_epochs: int = 4  # passes over each rollout
    num_minibatches: int = 4  # minibatches per pass
    normalize_advantages: bool = True  # per minibatch
    adam_eps: float = 1e-5  # Adam's epsilon
    # Stratified shuffling: the env axis is cut into this many contiguous blocks, each shuffled on its own,
    # and every minibatch takes an equal share of every block. With the env axis sharded over D devices
    # (D dividing shuffle_blocks) each device then builds its share of each minibatch from its own envs, so
    # the update partitions (one gradient all-reduce per step) instead of all-gathering the rollout. The
    # result depends on shuffle_blocks, never on D. 1 = one global shuffle.
    shuffle_blocks: int = 1

    def __post_init__(self):
        for name in ("learning_rate", "clip_eps", "max_grad_norm", "adam_eps"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"PPOConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("vf_coef", "ent_coef"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"PPOConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise ConfigError(f"PPOConfig.gamma must be in (0, 1] and gae_lambda in [0, 1], got {self.gamma!r}, "
                              f"{self.gae_lambda!r}")
        for name in ("num_epochs", "num_minibatches", "shuffle_blocks"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"PPOConfig.{name} must be an integer >= 1, got {value!r}")


# --------------------------------------------------------------------------------------------------- GAE
def bootstrap_values(
    values: jax.Array,
    last_value: jax.Array,
    truncated: jax.Array | None = None,
    final_values: jax.Array | None = None,
) -> jax.Array:
    """V(s_{t+1}) for each step of a (T, B) rollout whose envs auto-reset.

    After an auto-reset, values[t+1] belongs to the *new* episode. That is harmless on termination (GAE
    drops the bootstrap) but wrong on truncation, where the episode's real next state still has value:
    pass `final_values` (T, B), V of the pre-reset observation, and it is used wherever `truncated`.
    """
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)
    if final_values is not None:
        if truncated is None:
            raise ValueError("final_values needs the truncated mask that says where to use them")
        next_values = jnp.where(truncated, final_values, next_values)
    return next_values


def gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    *,
    gamma: float = 0.99,
    lam: float = 0.95,
    discount: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation over (T, B) arrays; returns (advantages, value targets).

    terminated: the next state is terminal, worth 0, so no bootstrap.
    truncated: the episode was cut (time limit); bootstrap from next_values but stop the trace there.
    discount: optional per-step discount (T, B) replacing `gamma`, e.g. gamma**k for a macro action that
    lasted k env steps; the trace decays by discount * lam per decision.
    """
    terminated = terminated.astype(rewards.dtype)
    episode_ends = jnp.maximum(terminated, truncated.astype(rewards.dtype))
    discount = jnp.full_like(rewards, gamma) if discount is None else discount.astype(rewards.dtype)
    deltas = rewards + discount * (1.0 - terminated) * next_values - values
    trace_decay = discount * lam * (1.0 - episode_ends)

    def backward(next_advantage, step):
        delta, decay = step
        advantage = delta + decay * next_advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(
        backward, jnp.zeros_like(rewards[0]), (deltas, trace_decay), reverse=True
    )
    return advantages, advantages + values


# -------------------------------------------------------------------------------------------------- loss
def ppo_loss(
    log_prob: jax.Array,
    old_log_prob: jax.Array,
    advantages: jax.Array,
    value: jax.Array,
    old_value: jax.Array,
    returns: jax.Array,
    entropy: jax.Array,
    config: PPOConfig,
    axis_name: str | None = None,
    mask: jax.Array | None = None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Clipped surrogate + value loss + entropy bonus, all means over the given samples.

    axis_name: the samples are this device's equal share of a minibatch split over a mapped axis; the
    advantages are then normalised with the whole minibatch's mean and std.
    mask: only the samples where it is set count (a fixed-shape grid with sparse samples, e.g. the
    strategist's calls on the driver's step grid)."""
    if mask is not None:
        mask = mask.astype(jnp.float32)

    def mean(x):
        return x.mean() if mask is None else jnp.sum(x * mask) / jnp.maximum(mask.sum(), 1.0)

    if config.normalize_advantages:
        advantages = standardize(advantages, axis_name, mask)
    log_ratio = log_prob - old_log_prob
    ratio = jnp.exp(log_ratio)
    surrogate = jnp.minimum(
        ratio * advantages, jnp.clip(ratio, 1.0 - config.clip_eps, 1.0 + config.clip_eps) * advantages
    )
    policy_loss = -mean(surrogate)

    value_error = jnp.square(value - returns)
    if config.clip_value:
        clipped = old_value + jnp.clip(value - old_value, -config.clip_eps, config.clip_eps)
        value_error = jnp.maximum(value_error, jnp.square(clipped - returns))
    value_loss = 0.5 * mean(value_error)

    entropy = mean(entropy)
    total = policy_loss + config.vf_coef * value_loss - config.ent_coef * entropy
    metrics = {
        "loss": total,
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": entropy,
        # the low-variance estimator of KL(old || new): mean((r - 1) - log r)
        "approx_kl": mean((ratio - 1.0) - log_ratio),
        "clip_fraction": mean((jnp.abs(ratio - 1.0) > config.clip_eps).astype(jnp.float32)),
    }
    return total, metrics


def standardize(advantages: jax.Array, axis_name: str | None = None, mask: jax.Array | None = None) -> jax.Array:
    """Zero mean, unit std; with axis_name, over the samples of every device (two all-reduces); with mask,
    over the samples where it is set."""
    def mean(x):
        return x.mean() if mask is None else jnp.sum(x * mask) / jnp.maximum(mask.sum(), 1.0)

    centre = _axis_mean(mean(advantages), axis_name)
    std = jnp.sqrt(_axis_mean(mean(jnp.square(advantages - centre)), axis_name))
    return (advantages - centre) / (std + 1e-8)


def _axis_mean(x, axis_name):
    return x if axis_name is None else jax.lax.pmean(x, axis_name)


# ------------------------------------------------------------------------------------------------ update
def make_optimizer(config: PPOConfig, num_updates: int | None = None,
                   scalable: bool = False) -> optax.GradientTransformation:
    """Global-norm clipping then Adam; with `anneal_lr`, the rate decays linearly to 0 over the
    num_updates * epochs * minibatches gradient steps of the run. `scalable`: a last step multiplies the
    update by a factor kept in the optimiser state (1 at init; `set_lr_scale`), so runs with different
    learning rates share one program and can be vmapped together."""
    learning_rate: float | optax.Schedule = config.learning_rate
    if config.anneal_lr:
        if num_updates is None:
            raise ValueError("anneal_lr needs num_updates to know where the schedule ends")
        steps = num_updates * config.num_epochs * config.num_minibatches
        learning_rate = optax.linear_schedule(config.learning_rate, 0.0, steps)
    # flatten: one concatenated vector instead of one small op per parameter leaf (faster to compile)
    steps = [optax.clip_by_global_norm(config.max_grad_norm), optax.adam(learning_rate, eps=config.adam_eps)]
    if scalable:
        steps.append(optax.inject_hyperparams(optax.scale)(step_size=1.0))
    return optax.flatten(optax.chain(*steps))


def set_lr_scale(opt_state, factor):
    """The optimiser state of a `scalable` optimiser with its learning-rate factor set (traceable)."""
    def injected(node) -> bool:  # optax's Inject(Stateful)HyperparamsState, whichever this version makes
        return hasattr(node, "hyperparams") and hasattr(node, "_replace")

    def fix(node):
        if injected(node):
            return node._replace(hyperparams={**node.hyperparams, "step_size": jnp.asarray(factor, jnp.float32)})
        return node

    return jax.tree_util.tree_map(fix, opt_state, is_leaf=injected)


LossFn = Callable[[Any, Any], tuple[jax.Array, dict[str, jax.Array]]]


def update(
    train_state: TrainState,
    batch: Any,
    key: jax.Array,
    loss_fn: LossFn,
    config: PPOConfig,
    axis_name: str | None = None,
) -> tuple[TrainState, dict[str, jax.Array]]:
    """`num_epochs` passes over `batch`, each a fresh shuffle of the env axis cut into `num_minibatches`.

    batch: pytree whose every leaf is (T, B, ...); a leaf with no time axis (e.g. an initial LSTM carry)
    is stored as (1, B, ...). Returns the new state and the metrics averaged over all gradient steps.
    axis_name: inside `shard_map` over the env axis, batch is this device's envs; gradients and metrics are
    averaged over the devices, and with `shuffle_blocks` the result is the one device's result.
    """
    num_envs = jax.tree_util.tree_leaves(batch)[0].shape[1]  # this device's share when axis_name is set
    blocks, num_minibatches = config.shuffle_blocks, config.num_minibatches
    shards = 1 if axis_name is None else jax.lax.axis_size(axis_name)
    if blocks % shards:
        raise ValueError(f"ppo.shuffle_blocks ({blocks}) must be a multiple of the {shards} devices the env "
                         "axis is split over (each device shuffles whole blocks)")
    local_blocks = blocks // shards
    if num_envs % (local_blocks * num_minibatches):
        what = f"{num_minibatches} minibatches" + (f" x {local_blocks} shuffle blocks" if local_blocks > 1 else "")
        raise ValueError(f"env axis {num_envs} does not split into {what}")
    envs_per_minibatch = num_envs // num_minibatches
    block_size = num_envs // local_blocks
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def split(leaf, permutations):
        # (T, B) -> (T, K, B/K): shuffle inside each block, then minibatch m = slice m of every block (one
        # block: a plain shuffle of the env axis cut into M)
        t, rest = leaf.shape[0], leaf.shape[2:]
        leaf = leaf.reshape(t, local_blocks, block_size, *rest)
        leaf = jax.vmap(lambda part, perm: jnp.take(part, perm, axis=1), in_axes=(1, 0), out_axes=1)(
            leaf, permutations)
        leaf = leaf.reshape(t, local_blocks, num_minibatches, block_size // num_minibatches, *rest)
        leaf = jnp.moveaxis(leaf, 2, 0)  # (M, T, K, B/(K M), ...)
        return leaf.reshape(num_minibatches, t, envs_per_minibatch, *rest)

    def minibatch_step(state, minibatch):
        (_, metrics), grads = grad_fn(state.params, minibatch)
        if axis_name is not None:  # data parallel: every device holds an equal share of the minibatch
            # one all-reduce of one flat vector: each collective is a rendezvous of the devices
            flat, unflatten = ravel_pytree((grads, metrics))
            grads, metrics = unflatten(jax.lax.pmean(flat, axis_name))
        return state.apply_gradients(grads=grads), metrics

    def epoch(state, epoch_key):
        # block k is shuffled by key k of the epoch, whichever device holds it (one block: the epoch's key)
        block_keys = epoch_key[None] if blocks == 1 else jax.random.split(epoch_key, blocks)
        if shards > 1:
            block_keys = jax.lax.dynamic_slice_in_dim(
                block_keys, jax.lax.axis_index(axis_name) * local_blocks, local_blocks)
        permutations = jax.vmap(lambda k: jax.random.permutation(k, block_size))(block_keys)
        minibatches = jax.tree_util.tree_map(lambda leaf: split(leaf, permutations), batch)
        return jax.lax.scan(minibatch_step, state, minibatches)

    train_state, metrics = jax.lax.scan(epoch, train_state, jax.random.split(key, config.num_epochs))
    return train_state, jax.tree_util.tree_map(jnp.mean, metrics)
