"""Contact between cars, and with static obstacles: cars are discs that must not overlap.

Resolution is positional (push the discs apart along the line of centres, a few Jacobi sweeps), and a car in
contact loses some speed. Cheap for the 1-4 cars of a race and exact for two; the test checks no overlap.
"""

from __future__ import annotations

import jax.numpy as jnp

CONTACT_SWEEPS = 8


def separate_cars(xy, active, radius, sweeps: int = CONTACT_SWEEPS):
    """Push overlapping active cars apart. xy: (C, 2). Returns (xy, in_contact (C,))."""
    n = xy.shape[0]
    if n == 1:
        return xy, jnp.zeros((1,), bool)
    both = active[:, None] & active[None, :] & ~jnp.eye(n, dtype=bool)
    # A tiny fixed offset breaks the tie when two centres coincide exactly.
    tie = jnp.stack([jnp.cos(jnp.arange(n)), jnp.sin(jnp.arange(n))], axis=-1) * 1e-4
    touched = jnp.zeros(n, bool)
    for _ in range(sweeps):
        diff = xy[:, None, :] - xy[None, :, :] + (tie[:, None, :] - tie[None, :, :])
        dist = jnp.sqrt(jnp.sum(diff**2, axis=-1) + 1e-12)
        # Push a little further than needed so the result clears the threshold after rounding.
        overlap = jnp.where(both, jnp.maximum(2.0 * radius * 1.01 - dist, 0.0), 0.0)
        touched = touched | jnp.any(overlap > 0, axis=1)
        push = 0.5 * jnp.sum((overlap / dist)[..., None] * diff, axis=1)
        xy = xy + jnp.where(active[:, None], push, 0.0)
    return xy, touched


def push_out_of_obstacles(xy, obstacles, radius):
    """Move cars out of static discs (x, y, r). Returns (xy, hit (C,))."""
    if obstacles.shape[0] == 0:
        return xy, jnp.zeros(xy.shape[0], bool)
    diff = xy[:, None, :] - obstacles[None, :, :2]
    dist = jnp.sqrt(jnp.sum(diff**2, axis=-1) + 1e-12)
    reach = obstacles[None, :, 2] + radius
    overlap = jnp.maximum(reach - dist, 0.0)
    push = jnp.sum((overlap / dist)[..., None] * diff, axis=1)
    return xy + push, jnp.any(overlap > 0, axis=1)
