"""Physical-limit lap times: a forward-backward velocity profile under the car's limits, on a given line.

Three lines are measured, all inside the road by `margin` (a car's half width):

* the centreline;
* the minimum-curvature line (the classic yardstick): the lateral offsets alpha along the centreline normals
  that minimise sum_i kappa_i^2 ds_i, kappa from the periodic cubic spline through the line's points (at its
  knots). Curvature is linearised in alpha about the current line, which makes a bounded linear least-squares
  problem, solved exactly (`box_lsq`: projected Newton, then a primal active-set finish, on exact float32-pair
  gradients); then the problem is linearised again about the new line. The first few linearisations are the
  classic frozen-tangent form (curvature of the reference line plus a term linear in alpha through the second
  derivative of alpha n); the rest are full (Gauss-Newton), so the iteration ends at the minimum of the objective
  itself, not at the frozen form's fixed point (which sits some 0.4 % higher in the objective);
* the minimum-lap-time line: from the min-curvature line, projected Adam on the offsets driven by the gradient of
  the lap time (with its caps softened); the best line seen is kept, so it is never slower than its start.

The profile is integrated on the spline resampled `substeps` times per point (Heun steps in v^2): it respects
the friction circle (cornering takes its share first; traction and brakes share what is left), the power and
traction limits, drag and rolling resistance (against the car when it accelerates, with it when it brakes), the
top speed, the car's mass with its fuel and the grip of its tyres and of the road. It is periodic (two passes
around the lap). Everything is jit-able and vmaps over tracks; a track's min-curvature line is the same computed
alone or inside a batch (bit for bit on the CPU this was written on: the solution is fixed by elementwise
operations and fixed-order sums only).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxrace.sim import resources
from jaxrace.sim.car import GRAVITY
from jaxrace.sim.track import Track

MARGIN = 1.5  # m kept between the car's centre and the road edge
SUBSTEPS = 4  # profile samples per track point (256 points: 0.45-1.4 m steps on 450-1400 m laps)
RELINEARISE = 10  # min-curvature subproblems solved (each about the previous one's line) ...
FROZEN = 3  # ... the first ones in the frozen-tangent form
MIN_TIME_STEPS = 300
MIN_TIME_LR = 0.01  # m, Adam's peak step on the offsets (warm-up over the first fifth, cosine decay after)
MIN_TIME_SMOOTH = 0.03  # width of the softened caps in the profile the min-time search differentiates


def closed_geometry(xy):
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


def _norm(v):
    """Length of 2-vectors (last axis). Written out: jnp.linalg.norm rounds differently inside vmap."""
    return jnp.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2)


def _sqrt(x):
    """sqrt(max(x, 0)) with a finite gradient everywhere (0 at and below 0)."""
    pos = x > 1e-12
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


# -- periodic cubic spline with unit knot spacing --------------------------------------------------------------
#
# The knot second derivatives m of the spline through values y solve (m[i-1] + 4 m[i] + m[i+1]) / 6 = D2 y,
# D2 y = y[i+1] - 2 y[i] + y[i-1]. Differences are taken first (exact in float32 for nearby values, where a dense
# product with coordinates of ~200 m would lose four digits), and the circulant system is solved by Jacobi
# sweeps: elementwise only, so a track gives the same bits alone and inside a vmapped batch.

_JACOBI_SWEEPS = 40  # the sweep contracts by 1/2: 40 sweeps are far below float32 resolution


def _second_difference(y):
    return (jnp.roll(y, -1, axis=0) - y) - (y - jnp.roll(y, 1, axis=0))


def _spline_solve(d):
    """m with (m[i-1] + 4 m[i] + m[i+1]) / 6 = d (periodic, along axis 0)."""

    def sweep(m, _):
        return 1.5 * d - 0.25 * (jnp.roll(m, 1, axis=0) + jnp.roll(m, -1, axis=0)), None

    m, _ = jax.lax.scan(sweep, 1.5 * d, None, _JACOBI_SWEEPS)
    return m


def _knot_derivatives(y):
    """(y', y'') of the periodic cubic spline at its knots (unit spacing), along axis 0."""
    m = _spline_solve(_second_difference(y))
    central = 0.5 * (jnp.roll(y, -1, axis=0) - jnp.roll(y, 1, axis=0))
    dm = jnp.roll(m, -1, axis=0) - jnp.roll(m, 1, axis=0)
    return central - dm / 12.0, m


@functools.cache
def _derivative_matrices(n: int):
    """float64 (D1, D2), (n, n): the knot first and second derivatives of the periodic cubic spline as linear
    maps of its values. Both circulant: D2 = (second difference) / (spline system), in Fourier space, and
    D1 = central difference (1 - D2 / 6)."""

    def eig(entries):
        c = np.zeros(n)
        for k, v in entries.items():
            c[k % n] += v
        return np.fft.fft(c)

    second = eig({0: -2.0, 1: 1.0, -1: 1.0}) / eig({0: 4 / 6, 1: 1 / 6, -1: 1 / 6})
    first = eig({-1: 0.5, 1: -0.5}) * (1.0 - second / 6.0)
    idx = (np.arange(n)[:, None] - np.arange(n)[None, :]) % n
    return np.real(np.fft.ifft(first))[idx], np.real(np.fft.ifft(second))[idx]


def spline_samples(xy, substeps: int = SUBSTEPS, offset=None):
    """The closed periodic cubic spline through xy (N, 2) (plus `offset` (N, 2), added after differencing, for
    precision), sampled `substeps` times per knot interval.

    Returns (ds, kappa, knot): ds[j] the arc length from sample j to j+1 (trapezoid on |r'|), kappa[j] the
    signed curvature at sample j, knot[j] the nearest knot (for per-point road data such as friction)."""
    n = xy.shape[0]
    step = jnp.roll(xy, -1, axis=0) - xy
    diff2 = _second_difference(xy)
    if offset is not None:
        step = step + (jnp.roll(offset, -1, axis=0) - offset)
        diff2 = diff2 + _second_difference(offset)
    m = _spline_solve(diff2)
    f = (jnp.arange(substeps) / substeps)[None, :, None]
    m0, m1 = m[:, None], jnp.roll(m, -1, axis=0)[:, None]
    r1 = step[:, None] + (-(3 * (1 - f) ** 2 - 1) * m0 + (3 * f**2 - 1) * m1) / 6
    r2 = (1 - f) * m0 + f * m1
    r1, r2 = r1.reshape(-1, 2), r2.reshape(-1, 2)
    speed = _norm(r1)
    kappa = (r1[:, 0] * r2[:, 1] - r1[:, 1] * r2[:, 0]) / jnp.maximum(speed, 1e-6) ** 3
    ds = 0.5 * (speed + jnp.roll(speed, -1)) / substeps
    knot = (jnp.arange(n)[:, None] + (jnp.arange(substeps) >= substeps / 2)[None, :]) % n
    return ds, kappa, knot.reshape(-1)


def curvature_energy(xy, substeps: int = SUBSTEPS, offset=None):
    """Integral of squared curvature over arc length (1/m) of the spline through the closed line xy."""
    ds, kappa, _ = spline_samples(xy, substeps, offset)
    return jnp.sum(kappa**2 * ds)


# -- the velocity profile --------------------------------------------------------------------------------------


def _softmin(a, b, tau):
    """min(a, b), smoothed over a width tau (None: the plain min)."""
    if tau is None:
        return jnp.minimum(a, b)
    return jnp.minimum(a, b) - tau * jnp.log1p(jnp.exp(-jnp.abs(a - b) / tau))


def limit_profile(ds, kappa, params, grip_scale=1.0, fuel=1.0, smooth=None):
    """Fastest speed at each point of a closed line (m/s), and the lap time it gives (s).

    ds[i] is the length from point i to i+1; kappa[i] the curvature at point i; grip_scale multiplies the car's
    mu (scalar or (N,): road friction, tyre grip); fuel is the tank level (its mass is carried).
    Between points the speed is integrated in v^2 with Heun's method; the lap time takes the acceleration as
    uniform over each step (dt = 2 ds / (v[i] + v[i+1])).
    """
    car = params.car
    n = ds.shape[0]
    mass = car.mass + params.resources.fuel_mass * fuel
    grip = car.mu * GRAVITY * jnp.broadcast_to(jnp.asarray(grip_scale, jnp.float32), (n,))
    k = jnp.abs(kappa)
    u_corner = jnp.minimum(grip / jnp.maximum(k, 1e-9), car.top_speed**2)  # v^2 at the cornering limit
    rolling = car.rolling * GRAVITY

    def room(u, i):
        return _sqrt(grip[i] ** 2 - (u * k[i]) ** 2)

    def accel(u, i):  # dv/dt while accelerating (= 0.5 d(v^2)/ds)
        drive = jnp.minimum(car.max_drive_force, car.max_power / jnp.maximum(_sqrt(u), 1.0)) / mass
        return jnp.minimum(drive, room(u, i)) - car.drag * u / mass - rolling

    def decel(u, i):  # -dv/dt while braking
        return jnp.minimum(car.max_brake_force / mass, room(u, i)) + car.drag * u / mass + rolling

    def heun(rate, u, here, there, h, cap):
        r0 = rate(u, here)
        u_pred = jnp.clip(u + 2 * h * r0, 0.0, cap)
        u_new = jnp.maximum(u + h * (r0 + rate(u_pred, there)), 0.0)
        return _softmin(u_new, cap, None if smooth is None else smooth * cap)

    idx = jnp.arange(2 * n) % n

    def forward(u, i):
        j = (i + 1) % n
        u_next = heun(accel, u, i, j, ds[i], u_corner[j])
        return u_next, u_next

    _, fwd = jax.lax.scan(forward, jnp.zeros(()), idx)
    u_fwd = _softmin(jnp.roll(fwd[n:], 1), u_corner, None if smooth is None else smooth * u_corner)

    def backward(u_next, i):
        j = (i + 1) % n
        u_here = heun(decel, u_next, j, i, ds[i], u_fwd[i])
        return u_here, u_here

    _, bwd = jax.lax.scan(backward, u_fwd[0], idx[::-1])
    u_bwd = bwd[::-1][:n]
    v = _sqrt(_softmin(u_fwd, u_bwd, None if smooth is None else smooth * u_fwd))
    lap_time = jnp.sum(2.0 * ds / jnp.maximum(v + jnp.roll(v, -1), 1e-3))
    return v, lap_time


def limit_grip(track: Track, params, tire=1.0, resource_mode: str = "physical", compound=resources.MEDIUM,
               fuel=1.0):
    """Per-point grip multiplier as the env applies it on the road: surface friction x the tyres' grip factor
    for their level and compound x the load effect of the fuel aboard (physical mode; the paper mode's levels
    have no effect on the car)."""
    if resource_mode == "paper":
        return track.friction
    mass = params.car.mass + params.resources.fuel_mass * jnp.asarray(fuel, jnp.float32)
    return (track.friction * resources.grip_factor(jnp.asarray(tire, jnp.float32), params.resources, compound)
            * resources.load_grip(params.car.mass, mass, params.resources))


def _effective_fuel(fuel, resource_mode: str):
    return jnp.ones(()) if resource_mode == "paper" else jnp.asarray(fuel, jnp.float32)


# -- compensated arithmetic (float32 pairs) for exact least-squares gradients --------------------------------


def _split(a):
    """a = hi + lo with 12 significant bits each (the low mantissa bits masked off): products of halves are
    exact in float32."""
    hi = jax.lax.bitcast_convert_type(jax.lax.bitcast_convert_type(a, jnp.int32) & jnp.int32(~0xFFF), a.dtype)
    return hi, a - hi


def _exact_products(a, b):
    """The products a b (broadcast) as four exact float32 partial products, stacked on the last axis.

    Exact partial products keep the error-free sums below valid even where XLA fuses a product into a sum as a
    multiply-add (it does, optimization barriers notwithstanding): rounding an exact product is no rounding."""
    ah, al = _split(a)
    bh, bl = _split(b)
    return jnp.concatenate([ah * bh, ah * bl, al * bh, al * bl], axis=-1)


def _two_sum(a, b):
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _compensated_sum(p, e=None):
    """sum(p) (+ sum(e), summed plainly: small corrections) along the last axis, as (hi, lo): a pairwise tree of
    error-free additions."""
    n = p.shape[-1]
    e = jnp.zeros_like(p) if e is None else e
    width = 1 << max(n - 1, 0).bit_length()
    pad = [(0, 0)] * (p.ndim - 1) + [(0, width - n)]
    p, e = jnp.pad(p, pad), jnp.pad(e, pad)
    while p.shape[-1] > 1:
        half = p.shape[-1] // 2
        p, err = _two_sum(p[..., :half], p[..., half:])
        e = e[..., :half] + e[..., half:] + err
    return p[..., 0], e[..., 0]


def lsq_gradient(a, b, x):
    """a^T (a x - b), accurate to float32 rounding of the result (not of its terms): residual and gradient are
    summed from exact partial products in float32 pairs, so the optimum is resolved even where a^T a is
    ill-conditioned, and the result does not depend on how XLA fuses or batches the sums."""
    s, s_lo = _compensated_sum(_exact_products(a, x[None, :]))
    r, r_lo = _two_sum(s, -b)
    r_lo = r_lo + s_lo
    terms = _exact_products(a.T, r[None, :])
    g, g_lo = _compensated_sum(terms, jnp.concatenate([a.T * r_lo[None, :], jnp.zeros_like(terms[:, a.shape[0]:])],
                                                      axis=-1))
    return g + g_lo


# -- lines -----------------------------------------------------------------------------------------------------


def normals(track: Track):
    return jnp.stack([-jnp.sin(track.heading), jnp.cos(track.heading)], axis=-1)


def line_xy(track: Track, alpha):
    """Points of the line with lateral offsets alpha (left positive) from the centreline."""
    return track.xy + alpha[:, None] * normals(track)


def offset_bounds(track: Track, margin: float = MARGIN):
    bound = jnp.maximum(track.half_width - margin, 0.0)
    return -bound, bound


def curvature_subproblem(track: Track, alpha_ref, margin: float = MARGIN, full: bool = True):
    """The min-curvature problem linearised about the line with offsets alpha_ref: (A, b, lo, hi) with
    |A alpha - b|^2 the linearisation of sum_i kappa_i^2 ds_i, over lo <= alpha <= hi.

    kappa_i = (x'_i y''_i - y'_i x''_i) / |r'_i|^3 at the spline knots, ds_i = |r'_i| (arc length per knot), the
    line r = centreline + alpha n; the residual is rho_i = kappa_i sqrt(ds_i). `full`: its first-order Taylor
    expansion in alpha (Gauss-Newton: r', r'' and ds all move with alpha). Otherwise the classic frozen form:
    r' and ds from the reference line, r'' linear in alpha (the normal's bending included). Both equal the
    reference line's own rho at alpha = alpha_ref."""
    d1m, d2m = (jnp.asarray(m, jnp.float32) for m in _derivative_matrices(track.num_points))
    nx, ny = normals(track)[:, 0], normals(track)[:, 1]
    c1, c2 = _knot_derivatives(track.xy)
    o1, o2 = _knot_derivatives(alpha_ref[:, None] * normals(track))
    r1 = c1 + o1
    speed = _norm(r1)
    scale = speed**-2.5
    ax, ay = r1[:, 0] * scale, r1[:, 1] * scale
    bending = ax[:, None] * d2m * ny[None, :] - ay[:, None] * d2m * nx[None, :]
    lo, hi = offset_bounds(track, margin)
    if not full:
        return bending, -(ax * c2[:, 1] - ay * c2[:, 0]), lo, hi
    r2 = c2 + o2
    rho = (r1[:, 0] * r2[:, 1] - r1[:, 1] * r2[:, 0]) * scale
    turn = (nx[None, :] * r2[:, 1:2] - ny[None, :] * r2[:, 0:1]) * scale[:, None]
    stretch = 2.5 * (rho / speed**2)[:, None] * (r1[:, 0:1] * nx[None, :] + r1[:, 1:2] * ny[None, :])
    jac = bending + d1m * (turn - stretch)
    at_ref, at_ref_lo = _compensated_sum(_exact_products(jac, alpha_ref[None, :]))
    return jac, (at_ref - rho) + at_ref_lo, lo, hi


def box_lsq(a, b, lo, hi, x0=None, tol: float = 5e-6, max_iter: int = 100):
    """argmin |a x - b|^2 over lo <= x <= hi, exactly. Returns (x, iterations, converged).

    Two phases, both driven by the exact gradient (`lsq_gradient`) and Newton steps on the free variables (LU
    of the free block of a^T a with a ridge at float32 rounding level; repeated steps refine like iterative
    refinement, so the ill-conditioning of a^T a does not limit the result):

    1. projected Newton (Bertsekas 1982), which moves many variables onto or off their bounds per step:
       variables within eps of a bound with the gradient pushing outwards are held (a diagonal step), the
       others take the Newton step; the step is projected onto the box with an Armijo backtrack on the exact
       change of the objective. Until a step moves x by under 1e-4 m (or `max_iter` steps).
    2. a primal active-set method, which finishes exactly: the working set holds the variables at a bound; a
       Newton step that would cross a bound stops there and holds that variable; once steps are under `tol`
       (m), the held variable with the most wrongly signed multiplier is released, and when none is, x is the
       optimum (the KKT conditions hold to float32 rounding). At most `max_iter` steps.

    Everything is elementwise or a fixed-shape solve, so it vmaps. Where it stops is fixed by the exact gradient
    alone (elementwise products, fixed-order sums); the LU solves and the line search only steer, so a converged
    result does not depend on the batch it is computed in."""
    n = a.shape[1]
    h = a.T @ a
    diag = jnp.maximum(jnp.diagonal(h), 1e-30)
    scale = jnp.max(diag)
    ridge = 1e-7 * scale
    mu_tol = 1e-9 * scale
    index = jnp.arange(n)
    trials = 0.5 ** jnp.arange(30, dtype=jnp.float32)
    x0 = jnp.clip(jnp.zeros(n) if x0 is None else x0, lo, hi)

    def newton(free, grad):
        m = jnp.where(free[:, None] & free[None, :], h, 0.0) + jnp.diag(jnp.where(free, ridge, 1.0))
        return jnp.where(free, jnp.linalg.solve(m, -jnp.where(free, grad, 0.0)), 0.0)

    def projected_newton(state):
        x, it, _ = state
        grad = lsq_gradient(a, b, x)
        eps = jnp.minimum(1e-2, jnp.max(jnp.abs(x - jnp.clip(x - grad / diag, lo, hi))))
        held = ((x <= lo + eps) & (grad > 0)) | ((x >= hi - eps) & (grad < 0))
        d = jnp.where(held, -grad / diag, newton(~held, grad))
        cand = jnp.clip(x[None] + trials[:, None] * d[None], lo, hi)
        dx = cand - x[None]
        lin = dx @ grad
        change = lin + 0.5 * jnp.sum((dx @ a.T) ** 2, axis=-1)  # exact change of the (halved) objective
        ok = (change <= 1e-4 * lin) & (lin < 0)
        x_new = jnp.where(jnp.any(ok), cand[jnp.argmax(ok)], x)
        return x_new, it + 1, jnp.max(jnp.abs(x_new - x))

    x, it1, _ = jax.lax.while_loop(lambda s: (s[1] < max_iter) & (s[2] > 1e-4), projected_newton,
                                   (x0, jnp.zeros((), jnp.int32), jnp.full((), jnp.inf)))

    def active_set(state):
        x, held_lo, held_hi, it, _ = state
        free = ~(held_lo | held_hi)
        grad = lsq_gradient(a, b, x)
        p = newton(free, grad)
        small = jnp.max(jnp.abs(p)) <= tol
        # stationary on the working set: release the most wrongly held variable, or stop
        mu = jnp.where(held_lo, grad, jnp.where(held_hi, -grad, jnp.inf))
        j = jnp.argmin(mu)
        release = small & (mu[j] < -mu_tol) & (index == j)
        # otherwise step, stopping at the first bound crossed
        reach = jnp.where(free & (p < 0), (lo - x) / jnp.where(p < 0, p, -1.0),
                          jnp.where(free & (p > 0), (hi - x) / jnp.where(p > 0, p, 1.0), jnp.inf))
        k = jnp.argmin(reach)
        hit = (reach[k] < 1.0) & (index == k)
        x_step = jnp.clip(x + jnp.clip(reach[k], 0.0, 1.0) * p, lo, hi)
        x_step = jnp.where(hit, jnp.where(p < 0, lo, hi), x_step)
        x = jnp.where(small, x, x_step)
        held_lo = jnp.where(small, held_lo & ~release, held_lo | (hit & (p < 0)))
        held_hi = jnp.where(small, held_hi & ~release, held_hi | (hit & (p > 0)))
        return x, held_lo, held_hi, it + 1, small & ~jnp.any(release)

    init = (x, x <= lo, x >= hi, jnp.zeros((), jnp.int32), jnp.zeros((), bool))
    x, _, _, it2, done = jax.lax.while_loop(lambda s: (s[3] < max_iter) & ~s[4], active_set, init)
    return x, it1 + it2, done


def min_curvature_offsets(track: Track, margin: float = MARGIN, relinearise: int = RELINEARISE,
                          frozen: int = FROZEN, tol: float = 5e-6, max_iter: int = 100):
    """Lateral offsets (N,) of the minimum-curvature line, kept `margin` metres (a car's half width) inside.

    `relinearise` bounded least-squares problems, each about the previous one's line (the first about the
    centreline), each solved exactly by `box_lsq`: the first `frozen` in the classic frozen-tangent form (robust
    from the centreline), the rest Gauss-Newton (full linearisation), which converge to the minimum of
    sum kappa^2 ds itself rather than to the frozen form's fixed point."""

    def solve(full):
        def step(alpha, _):
            a, b, lo, hi = curvature_subproblem(track, alpha, margin, full)
            alpha, _, _ = box_lsq(a, b, lo, hi, alpha, tol, max_iter)
            return alpha, None

        return step

    alpha = jnp.zeros(track.num_points)
    alpha, _ = jax.lax.scan(solve(False), alpha, None, min(frozen, relinearise))
    alpha, _ = jax.lax.scan(solve(True), alpha, None, max(relinearise - frozen, 0))
    return alpha


def racing_line(track: Track, margin: float = MARGIN):
    """(xy of the min-curvature line, its lateral offsets)."""
    alpha = min_curvature_offsets(track, margin)
    return line_xy(track, alpha), alpha


def line_lap_time(track: Track, alpha, params, grip_scale=None, fuel=1.0, substeps: int = SUBSTEPS, smooth=None):
    """Limit lap time (s) on the line with offsets alpha. grip_scale: (N,) per track point (default the road's
    friction, fresh tyres)."""
    grip_scale = track.friction if grip_scale is None else grip_scale
    ds, kappa, knot = spline_samples(track.xy, substeps, alpha[:, None] * normals(track))
    _, lap = limit_profile(ds, kappa, params, grip_scale[knot], fuel, smooth)
    return lap


def min_time_offsets(track: Track, params, alpha0, grip_scale=None, fuel=1.0, *, margin: float = MARGIN,
                     steps: int = MIN_TIME_STEPS, lr: float = MIN_TIME_LR, smooth: float = MIN_TIME_SMOOTH,
                     substeps: int = SUBSTEPS):
    """Offsets of a minimum-lap-time line, from alpha0: projected Adam on the limit lap time. Returns
    (offsets, lap time) of the best line seen (alpha0 included), judged by the exact lap time.

    The lap time is a min-of-many function of the line (each apex is set by its most curved sample), so its
    plain gradient is a poor guide beyond a few millimetres; the step follows the gradient of the profile with
    its caps softened (`smooth`, a fraction of the capped v^2), and a small warmed-up, decaying step."""
    lo, hi = offset_bounds(track, margin)

    def exact(alpha):
        return line_lap_time(track, alpha, params, grip_scale, fuel, substeps)

    surrogate_grad = jax.grad(lambda a: line_lap_time(track, a, params, grip_scale, fuel, substeps, smooth))
    schedule = optax.warmup_cosine_decay_schedule(0.0, lr, max(steps // 5, 1), max(steps, 1), lr / 20)
    opt = optax.adam(schedule)

    def body(carry, _):
        alpha, state, best, best_t = carry
        t = exact(alpha)
        better = t < best_t
        best, best_t = jnp.where(better, alpha, best), jnp.where(better, t, best_t)
        updates, state = opt.update(surrogate_grad(alpha), state)
        return (jnp.clip(alpha + updates, lo, hi), state, best, best_t), None

    alpha0 = jnp.clip(alpha0, lo, hi)
    init = (alpha0, opt.init(alpha0), alpha0, jnp.full((), jnp.inf))
    (alpha, _, best, best_t), _ = jax.lax.scan(body, init, None, steps)
    t_last = exact(alpha)
    best, best_t = jnp.where(t_last < best_t, alpha, best), jnp.minimum(t_last, best_t)
    return best, best_t


def limit_lines(track: Track, params, fuel=1.0, tire=1.0, *, resource_mode: str = "physical",
                margin: float = MARGIN, substeps: int = SUBSTEPS, min_time_steps: int = MIN_TIME_STEPS,
                compound=resources.MEDIUM):
    """(lap times, offsets): dicts keyed "centreline", "min_curvature", "min_time"."""
    grip = limit_grip(track, params, tire, resource_mode, compound=compound, fuel=fuel)
    fuel = _effective_fuel(fuel, resource_mode)
    zero = jnp.zeros(track.num_points)
    alpha_mc = min_curvature_offsets(track, margin)
    t_centre = line_lap_time(track, zero, params, grip, fuel, substeps)
    t_mc = line_lap_time(track, alpha_mc, params, grip, fuel, substeps)
    if min_time_steps > 0:
        alpha_mt, _ = min_time_offsets(track, params, alpha_mc, grip, fuel, margin=margin, steps=min_time_steps,
                                       substeps=substeps)
        t_mt = line_lap_time(track, alpha_mt, params, grip, fuel, substeps)
        # the search keeps its start among the candidates; the same evaluation decides
        keep = t_mt < t_mc
        alpha_mt, t_mt = jnp.where(keep, alpha_mt, alpha_mc), jnp.where(keep, t_mt, t_mc)
    else:
        alpha_mt, t_mt = alpha_mc, t_mc
    times = {"centreline": t_centre, "min_curvature": t_mc, "min_time": t_mt}
    offsets = {"centreline": zero, "min_curvature": alpha_mc, "min_time": alpha_mt}
    return times, offsets


def limit_lap_times(track: Track, params, fuel=1.0, tire=1.0, *, resource_mode: str = "physical",
                    margin: float = MARGIN, substeps: int = SUBSTEPS, min_time_steps: int = MIN_TIME_STEPS):
    """Physical-limit lap times (s) on the centreline, the min-curvature line (the yardstick) and the
    min-lap-time line, at the given fuel and tyre levels (those of the laps they are compared with).

    min_time_steps=0 skips the lap-time search ("min_time" is then the min-curvature time)."""
    times, _ = limit_lines(track, params, fuel, tire, resource_mode=resource_mode, margin=margin,
                           substeps=substeps, min_time_steps=min_time_steps)
    return times
