"""Physical-limit lap times: a closed form on a circle, the exact min-curvature solver against an independent
one, ordering of the three lines, grid convergence, batch independence, and fuel and tyre levels."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq, lsq_linear

from jaxrace.sim import lap_timing, reference, resources
from jaxrace.sim import track as tracks
from jaxrace.sim.car import GRAVITY
from jaxrace.sim.env import EnvConfig, RaceEnv

ENV = RaceEnv(EnvConfig())
PARAMS = ENV.default_params()
MIN_TIME_STEPS = 40  # the search keeps the best line it sees, so a short one still orders the times


def test_circle_matches_the_closed_form():
    # On a circle the car settles where the grip left after cornering just balances drag and rolling.
    radius, n = 60.0, 400
    theta = jnp.linspace(0, 2 * jnp.pi, n, endpoint=False)
    xy = radius * jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)
    ds, kappa = reference.closed_geometry(xy)
    v, lap = jax.jit(reference.limit_profile)(ds, kappa, PARAMS)
    car = PARAMS.car
    mass = car.mass + PARAMS.resources.fuel_mass
    mu_g = car.mu * GRAVITY

    def balance(u):
        room = np.sqrt(max(mu_g**2 - (u**2 / radius) ** 2, 0.0))
        return room - car.drag * u**2 / mass - car.rolling * GRAVITY

    v_eq = brentq(balance, 1.0, np.sqrt(mu_g * radius))
    np.testing.assert_allclose(np.asarray(v), v_eq, rtol=2e-3)
    np.testing.assert_allclose(float(lap), float(jnp.sum(ds)) / v_eq, rtol=2e-3)
    # the spline through (fewer, as far apart as a track's) points gives the same circle
    knots = radius * jnp.stack([jnp.cos(theta[::4]), jnp.sin(theta[::4])], -1)
    ds_s, kappa_s, _ = reference.spline_samples(knots)
    np.testing.assert_allclose(np.asarray(kappa_s), 1.0 / radius, rtol=1e-3)
    np.testing.assert_allclose(float(jnp.sum(ds_s)), 2 * np.pi * radius, rtol=1e-5)


def test_braking_counts_rolling_resistance():
    # A straight into a hairpin: the braking distance shrinks by what rolling resistance adds to the brakes.
    n, ds = 400, 1.0
    kappa = jnp.zeros(n).at[200].set(1.0 / 12.0)
    v, _ = jax.jit(reference.limit_profile)(jnp.full(n, ds), kappa, PARAMS)
    no_rolling = PARAMS.replace(car=PARAMS.car.replace(rolling=0.0))
    v0, _ = jax.jit(reference.limit_profile)(jnp.full(n, ds), kappa, no_rolling)
    # just before the hairpin the car is braking: more retarding force lets it arrive faster
    assert float(v[190]) > float(v0[190])


@pytest.fixture(scope="module")
def generated():
    pool = tracks.generate_pool(jax.random.PRNGKey(42), 4, ENV.config.track)
    lines = jax.jit(jax.vmap(lambda t: reference.limit_lines(t, PARAMS, min_time_steps=MIN_TIME_STEPS)))(pool)
    expert = jax.jit(jax.vmap(lambda t: lap_timing.flying_lap(ENV, PARAMS, t, 1.0, 1.0)))(pool)
    times, offsets = jax.tree_util.tree_map(np.asarray, lines)
    return pool, times, jax.tree_util.tree_map(np.asarray, expert), offsets


def test_lines_are_ordered_and_stay_on_the_road(generated):
    pool, times, _, offsets = generated
    assert np.all(times["min_time"] <= times["min_curvature"])
    assert np.all(times["min_curvature"] < times["centreline"])
    bound = ENV.config.track.half_width - reference.MARGIN
    for name in ("min_curvature", "min_time"):
        assert np.all(np.abs(offsets[name]) <= bound + 1e-5)
    # the exact line does reach the bounds (it is not an unconverged descent)
    assert np.all(np.mean(np.abs(offsets["min_curvature"]) >= bound - 1e-4, axis=1) > 0.02)


def test_nothing_beats_the_limit(generated):
    _, times, expert, _ = generated
    assert np.all(expert["completed"])
    assert np.all(expert["lap_time"] > times["centreline"])
    # The expert follows the centreline at 92 % of the grip, so it should sit near sqrt(1 / 0.92) = 1.043 times
    # the centreline limit; the exact min-curvature line is some 25-35 % faster than that.
    assert np.all(expert["lap_time"] < 1.1 * times["centreline"])
    assert np.all(expert["lap_time"] < 1.4 * times["min_curvature"])


def test_exact_solver_matches_an_independent_one(generated):
    # Same linearised subproblem, solved again by scipy in float64 (trust-region reflective): ours is no worse.
    pool, _, _, offsets = generated
    sub = jax.jit(reference.curvature_subproblem)
    solve = jax.jit(reference.box_lsq)
    for i in range(2):
        track = jax.tree_util.tree_map(lambda a, i=i: a[i], pool)
        for ref in (np.zeros(track.num_points, np.float32), offsets["min_curvature"][i]):
            a, b, lo, hi = sub(track, jnp.asarray(ref))
            x, _, converged = solve(a, b, lo, hi)
            assert bool(converged)
            a64, b64, lo64, hi64 = (np.asarray(z, np.float64) for z in (a, b, lo, hi))
            other = lsq_linear(a64, b64, bounds=(lo64, hi64), method="trf", tol=1e-14, max_iter=10000)

            def objective(z, a64=a64, b64=b64):
                return float(np.sum((a64 @ z - b64) ** 2))

            x64 = np.asarray(x, np.float64)
            assert np.all((x64 >= lo64) & (x64 <= hi64))
            assert objective(x64) <= objective(other.x) + 1e-6
            np.testing.assert_allclose(x64, other.x, atol=1e-3)


def test_grid_halving_moves_the_lap_time_little(generated):
    pool, times, _, offsets = generated
    fine = jax.jit(jax.vmap(lambda t, a: reference.line_lap_time(t, a, PARAMS, substeps=2 * reference.SUBSTEPS)))
    for name in ("centreline", "min_curvature"):
        t_fine = np.asarray(fine(pool, jnp.asarray(offsets[name])))
        assert np.all(np.abs(t_fine / times[name] - 1.0) < 2e-3)


def test_a_line_does_not_depend_on_its_batch(generated):
    pool, _, _, offsets = generated
    alone = jax.jit(reference.min_curvature_offsets)(jax.tree_util.tree_map(lambda a: a[1], pool))
    np.testing.assert_allclose(np.asarray(alone), offsets["min_curvature"][1], atol=1e-4)


def test_fuel_and_tyres_change_the_limit(generated):
    pool = generated[0]
    track = jax.tree_util.tree_map(lambda a: a[0], pool)
    fuel, tire = jnp.asarray([1.0, 0.2, 1.0]), jnp.asarray([1.0, 1.0, 0.5])
    limits = jax.jit(jax.vmap(lambda f, t: reference.limit_lap_times(track, PARAMS, f, t, min_time_steps=0)))
    times = jax.tree_util.tree_map(np.asarray, limits(fuel, tire))
    for name in ("centreline", "min_curvature"):
        full, light, worn = times[name]
        assert light < full < worn  # a lighter car is faster, a worn set slower
    # the grip is folded in as the env does it: road friction x the tyres' grip factor; the paper mode's levels
    # do not touch the car
    np.testing.assert_allclose(np.asarray(reference.limit_grip(track, PARAMS, 0.5)),
                               np.asarray(track.friction * resources.grip_factor(0.5, PARAMS.resources)))
    assert np.all(np.asarray(reference.limit_grip(track, PARAMS, 0.5, "paper")) == np.asarray(track.friction))
    assert float(reference._effective_fuel(0.2, "paper")) == 1.0
