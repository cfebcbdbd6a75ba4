"""Policy/value networks (flax.linen). They return raw outputs (logits, values); wrapping them in a
distribution is the trainer's job (jaxrace.distributions), so exported params stay plain arrays.

- PitMLP: the strategist, a small actor-critic MLP over the lap-level observation.
- DriverActor: the driver, frame -> encoder (jaxrace.encoders) -> LSTM -> squashed-Gaussian mean. It sees only
  the frame (with its HUD). Critic: asymmetric, it reads the env's track-relative feature vector, which is Markov
  for driving, so it needs no memory and no pixels; that keeps the value of a truncated episode's last
  observation cheap and lets the critic learn fast from the start.

Driver actions are a tanh-squashed Gaussian over three numbers in (-1, 1): steer, and throttle and brake mapped
to [0, 1] by (a + 1) / 2. Squashing (rather than a Beta) keeps the mode of a deterministic policy well defined at
the edges, which is where throttle and brake spend much of their time.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.learn.encoders import ENCODERS


def _scaled_normal(gain: float):
    """Variance-scaling init with the given gain. Not orthogonal (the usual PPO choice): its QR
    factorisations add seconds of XLA compile on CPU, a real share of a strategist run that trains in a few."""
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

    obs (..., obs_dim) floats in [0, 1] -> (logits (..., n_actions) over {stay out, box}, or {stay out, box with
    compound c and fuel f ...} (sim.stints), value (...,)).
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


ACTION_DIM = 3  # steer, throttle, brake


class ResetLSTM(nn.Module):
    """An LSTM scanned over time whose carry is zeroed where `resets` (the previous step's done) is set."""

    hidden: int

    @functools.partial(
        nn.scan, variable_broadcast="params", in_axes=0, out_axes=0, split_rngs={"params": False}
    )
    @nn.compact
    def __call__(self, carry, xs):
        inputs, resets = xs
        carry = jax.tree_util.tree_map(lambda c: jnp.where(resets[:, None], jnp.zeros_like(c), c), carry)
        carry, out = nn.OptimizedLSTMCell(self.hidden, name="cell")(carry, inputs)
        return carry, out

    @staticmethod
    def initial_carry(batch: int, hidden: int):
        return (jnp.zeros((batch, hidden)), jnp.zeros((batch, hidden)))


class DriverActor(nn.Module):
    """Frames -> encoder -> LSTM -> mean of the squashed Gaussian (and a learned, state-free log std)."""

    encoder: str = "patch"
    hidden: int = 256
    extra_inputs: int = 0  # numbers fed to the LSTM beside the frame (e.g. the strategist's box request)

    @nn.compact
    def __call__(self, carry, frames, resets, extra=None):
        """frames (T, B, H, W, 3) uint8, resets (T, B). Returns (carry, mean (T, B, 3), log_std (3,))."""
        z = ENCODERS[self.encoder](name="encoder")(frames)
        if self.extra_inputs:
            z = jnp.concatenate([z, extra], axis=-1)
        carry, h = ResetLSTM(self.hidden, name="lstm")(carry, (z, resets))
        mean = nn.Dense(ACTION_DIM, kernel_init=nn.initializers.orthogonal(0.01), name="head")(h)
        log_std = self.param("log_std", nn.initializers.constant(-0.7), (ACTION_DIM,))
        return carry, mean, log_std


class Critic(nn.Module):
    """Value from the privileged feature vector (asymmetric actor-critic)."""

    hidden: int = 256

    @nn.compact
    def __call__(self, features):
        init = nn.initializers.orthogonal(np.sqrt(2))
        x = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(features))
        x = nn.tanh(nn.Dense(self.hidden, kernel_init=init)(x))
        return nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(x)[..., 0]


def box_state_input(pending, box, width: int):
    """(..., width) the driver's extra input (width 1, or 0 for an actor without it): 1 where a stop is
    pending or called with this action (box > 0.5; None = no call now)."""
    called = pending if box is None else pending | (box > 0.5)
    return called.astype(jnp.float32)[..., None][..., :width]


def to_env_action(a, box=None):
    """(…, 3) squashed actions -> (…, 4) env actions [steer, throttle, brake, box]."""
    steer = a[..., 0]
    throttle = 0.5 * (a[..., 1] + 1.0)
    brake = 0.5 * (a[..., 2] + 1.0)
    box = jnp.zeros_like(steer) if box is None else box
    return jnp.stack([steer, throttle, brake, box], axis=-1)


def from_env_action(env_action):
    """Inverse of to_env_action for the first three numbers (used to imitate the expert)."""
    return jnp.stack(
        [env_action[..., 0], 2.0 * env_action[..., 1] - 1.0, 2.0 * env_action[..., 2] - 1.0], axis=-1
    )
