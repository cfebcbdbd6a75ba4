"""Policy/value networks (flax.linen). They return raw outputs (logits, values); wrapping them in a
distribution is the trainer's job (jaxrace.learn.distributions), so exported params stay plain arrays.

- PitMLP: the strategist, a small actor-critic MLP over the lap-level observation.
- (to come) the driver: CNN encoder -> LSTM -> continuous actor + critic.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


def _scaled_normal(gain: float):
    """Variance-scaling init with the given gain. Not orthogonal (the usual PPO choice): its QR
    factorisations add ~0.8 s of XLA compile on CPU (init: 2.6 s -> 1.8 s), a real share of a
    strategist run that trains in a few seconds."""
    return nn.initializers.variance_scaling(gain**2, "fan_in", "truncated_normal")


class MLPTower(nn.Module):
    """Dense layers with leaky ReLU (gain sqrt 2 init)."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.leaky_relu(nn.Dense(width, kernel_init=_scaled_normal(np.sqrt(2.0)))(x))
        return x


class PitMLP(nn.Module):
    """Strategist actor-critic: separate towers so the value's scale does not disturb the policy.

    obs (..., obs_dim) floats in [0, 1] -> (logits (..., n_actions) over {stay out, box}, value (...,)).
    """

    hidden: Sequence[int] = (64, 64)
    n_actions: int = 2

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        obs = obs.astype(jnp.float32)
        actor = MLPTower(self.hidden, name="actor")(obs)
        # small final gain: the initial policy is near uniform, so early exploration is even
        logits = nn.Dense(self.n_actions, kernel_init=_scaled_normal(0.01), name="actor_head")(actor)
        critic = MLPTower(self.hidden, name="critic")(obs)
        value = nn.Dense(1, kernel_init=_scaled_normal(1.0), name="critic_head")(critic)
        return logits, value[..., 0]
