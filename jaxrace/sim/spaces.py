"""Observation and action spaces of the registered envs: gymnax's own classes where gymnax is installed.

gymnax's wrappers check spaces with `isinstance` against `gymnax.environments.spaces`, so an env that is to run
under them must hand out those very classes. gymnax is an optional extra (it pulls seaborn and pandas, which a
user who only wants the envs does not need): without it, the same two classes are defined here with the same
attributes and calls (`sample(key)`, `contains(x)`, `shape`, `dtype`, `low`/`high`, `n`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


class _Box:
    """Arrays with elementwise bounds (gymnax.environments.spaces.Box's interface)."""

    def __init__(self, low, high, shape, dtype=jnp.float32):
        self.low, self.high, self.shape, self.dtype = low, high, tuple(shape), dtype

    def __repr__(self) -> str:
        return f"Box(shape={self.shape}, dtype={jnp.dtype(self.dtype).name})"

    def sample(self, key: jax.Array) -> jax.Array:
        if jnp.issubdtype(self.dtype, jnp.integer):
            return jax.random.randint(key, self.shape, self.low, jnp.asarray(self.high) + 1).astype(self.dtype)
        return jax.random.uniform(key, self.shape, minval=self.low, maxval=self.high).astype(self.dtype)

    def contains(self, x) -> jax.Array:
        return jnp.logical_and(jnp.all(x >= self.low), jnp.all(x <= self.high))


class _Discrete:
    """The integers 0 .. n - 1 (gymnax.environments.spaces.Discrete's interface)."""

    def __init__(self, num_categories: int, dtype=jnp.int32):
        self.n, self.shape, self.dtype = int(num_categories), (), jnp.dtype(dtype)

    def __repr__(self) -> str:
        return f"Discrete({self.n})"

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.randint(key, (), 0, self.n, dtype=self.dtype)

    def contains(self, x) -> jax.Array:
        x = jnp.asarray(x, self.dtype)
        return jnp.logical_and(x >= 0, x < self.n)


@functools.cache
def _classes():
    """(Box, Discrete): gymnax's when it imports (looked up on first use: importing gymnax takes seconds)."""
    try:
        from gymnax.environments import spaces
    except ImportError:
        return _Box, _Discrete
    return spaces.Box, spaces.Discrete


def box(low, high, shape, dtype=jnp.float32):
    """A Box space (gymnax's class where gymnax is installed)."""
    return _classes()[0](low, high, tuple(shape), dtype)


def discrete(n: int):
    """A Discrete space of n actions (gymnax's class where gymnax is installed)."""
    return _classes()[1](int(n))
