"""Action distributions for both layers. The only module that imports distrax.

Every distribution here offers the same four calls, so the PPO code never needs to know which one it holds:
`sample(seed)`, `log_prob(action)`, `entropy()`, `mode()`; each works on any leading batch shape.
"""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp
from flax import struct


def categorical(logits: jax.Array) -> distrax.Categorical:
    """Discrete actions (the strategist: 0 = stay out, 1 = box). `logits`: (..., n_actions)."""
    return distrax.Categorical(logits=logits)


# Actions of exactly +-1 have infinite pre-tanh preimage; clipping this far inside keeps log_prob finite
# for actions that came out of the env's own clip.
_TANH_EDGE = 1.0 - 1e-6


@struct.dataclass
class SquashedGaussian:
    """Diagonal Gaussian squashed by tanh into (-1, 1)^d (the driver's continuous controls).

    `entropy()` returns the entropy of the Gaussian before squashing: the squashed one has no closed form,
    and as a bonus term it only needs to keep the spread from collapsing.
    """

    mean: jax.Array  # (..., d) pre-tanh
    log_std: jax.Array  # (..., d), broadcastable to mean

    def _base(self) -> distrax.MultivariateNormalDiag:
        return distrax.MultivariateNormalDiag(self.mean, jnp.exp(jnp.broadcast_to(self.log_std, self.mean.shape)))

    def sample(self, seed: jax.Array) -> jax.Array:
        return jnp.tanh(self._base().sample(seed=seed))

    def sample_and_log_prob(self, seed: jax.Array) -> tuple[jax.Array, jax.Array]:
        pre = self._base().sample(seed=seed)
        return jnp.tanh(pre), self._log_prob_pre(pre)

    def _log_prob_pre(self, pre: jax.Array) -> jax.Array:
        # distrax.Tanh uses the overflow-safe form of log(1 - tanh(x)^2).
        log_det = distrax.Tanh().forward_log_det_jacobian(pre)
        return self._base().log_prob(pre) - jnp.sum(log_det, axis=-1)

    def log_prob(self, action: jax.Array) -> jax.Array:
        return self._log_prob_pre(jnp.arctanh(jnp.clip(action, -_TANH_EDGE, _TANH_EDGE)))

    def entropy(self) -> jax.Array:
        return self._base().entropy()

    def mode(self) -> jax.Array:
        return jnp.tanh(self.mean)


def squashed_gaussian(mean: jax.Array, log_std: jax.Array) -> SquashedGaussian:
    return SquashedGaussian(mean=mean, log_std=log_std)
