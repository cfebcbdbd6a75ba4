"""Physical-limit lap times: a forward-backward velocity profile under the car's limits, on a given line.

Two lines are measured: the centreline, and a minimum-curvature line (the classic yardstick: the line inside
the road that minimises the summed squared curvature, found here by projected gradient descent on the lateral
offsets). The profile respects the friction circle (cornering takes its share first), the power limit and
drag, and the top speed; it is periodic (two passes around the lap). Everything is jit-able.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from jaxrace.sim.car import GRAVITY
from jaxrace.sim.track import Track


def _closed_geometry(xy):
    """Segment lengths and curvature (from the turning angle at each point) of a closed polyline."""
    nxt, prv = jnp.roll(xy, -1, axis=0), jnp.roll(xy, 1, axis=0)
    seg = nxt - xy
    ds = jnp.linalg.norm(seg, axis=-1)
    back = xy - prv
    h_in = jnp.arctan2(back[:, 1], back[:, 0])
    h_out = jnp.arctan2(seg[:, 1], seg[:, 0])
    turn = (h_out - h_in + jnp.pi) % (2 * jnp.pi) - jnp.pi
    kappa = turn / jnp.maximum(0.5 * (ds + jnp.roll(ds, 1)), 1e-6)
    return ds, kappa


def limit_profile(ds, kappa, params, grip_scale=1.0, fuel=1.0):
    """Fastest speed at each point of a closed line (m/s), and the lap time it gives (s).

    ds[i] is the length from point i to i+1; kappa[i] the curvature at point i; friction per point may be
    folded into grip_scale (scalar or (N,)).
    """
    car = params.car
    n = ds.shape[0]
    mass = car.mass + params.resources.fuel_mass * fuel
    grip = car.mu * grip_scale * GRAVITY * jnp.ones(n)
    k = jnp.abs(kappa)
    v_corner = jnp.minimum(jnp.sqrt(grip / jnp.maximum(k, 1e-6)), car.top_speed)

    def room(v, i):
        return jnp.sqrt(jnp.maximum(grip[i] ** 2 - (v**2 * k[i]) ** 2, 0.0))

    def forward(v, i):
        drive = jnp.minimum(car.max_drive_force, car.max_power / jnp.maximum(v, 1.0)) / mass
        acc = jnp.minimum(drive, room(v, i)) - car.drag * v**2 / mass - car.rolling * GRAVITY
        v_next = jnp.minimum(jnp.sqrt(jnp.maximum(v**2 + 2 * acc * ds[i], 0.0)), v_corner[(i + 1) % n])
        return v_next, v_next

    idx = jnp.arange(2 * n) % n
    _, fwd = jax.lax.scan(forward, jnp.zeros(()), idx)
    v_fwd = jnp.minimum(jnp.roll(fwd[n:], 1), v_corner)

    def backward(v_next, i):
        dec = jnp.minimum(car.max_brake_force / mass, room(v_next, i)) + car.drag * v_next**2 / mass
        v_here = jnp.minimum(jnp.sqrt(v_next**2 + 2 * dec * ds[i]), v_fwd[i])
        return v_here, v_here

    _, bwd = jax.lax.scan(backward, v_fwd[0], idx[::-1])
    v = jnp.minimum(v_fwd, bwd[::-1][:n])
    v_mean = 0.5 * (v + jnp.roll(v, -1))
    lap_time = jnp.sum(ds / jnp.maximum(v_mean, 1e-3))
    return v, lap_time


def min_curvature_offsets(track: Track, margin: float = 1.5, iterations: int = 600, lr: float = 0.3):
    """Lateral offsets (N,) of a minimum-curvature line, kept `margin` metres (a car's half width) inside."""
    normal = jnp.stack([-jnp.sin(track.heading), jnp.cos(track.heading)], axis=-1)
    bound = track.half_width - margin

    def cost(alpha):
        p = track.xy + alpha[:, None] * normal
        second = jnp.roll(p, -1, axis=0) - 2 * p + jnp.roll(p, 1, axis=0)
        return jnp.sum(second**2)

    opt = optax.adam(lr)

    def body(carry, _):
        alpha, state = carry
        grads = jax.grad(cost)(alpha)
        updates, state = opt.update(grads, state)
        alpha = jnp.clip(optax.apply_updates(alpha, updates), -bound, bound)
        return (alpha, state), None

    alpha0 = jnp.zeros(track.num_points)
    (alpha, _), _ = jax.lax.scan(body, (alpha0, opt.init(alpha0)), None, iterations)
    return alpha


def racing_line(track: Track, margin: float = 1.5):
    """(xy of the min-curvature line, its lateral offsets)."""
    alpha = min_curvature_offsets(track, margin)
    normal = jnp.stack([-jnp.sin(track.heading), jnp.cos(track.heading)], axis=-1)
    return track.xy + alpha[:, None] * normal, alpha


def limit_lap_times(track: Track, params, fuel=1.0):
    """Physical-limit lap times (s) on the centreline and on the min-curvature line (the yardstick)."""
    ds_c, k_c = _closed_geometry(track.xy)
    _, t_centre = limit_profile(ds_c, k_c, params, track.friction, fuel)
    line, _ = racing_line(track)
    ds_m, k_m = _closed_geometry(line)
    _, t_line = limit_profile(ds_m, k_m, params, track.friction, fuel)
    return {"centreline": t_centre, "min_curvature": t_line}
