"""Physical-limit lap times: a closed form on a circle, and ordering on generated tracks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from jaxrace.race import reference
from jaxrace.sim import calibrate
from jaxrace.sim import track as tracks
from jaxrace.sim.car import GRAVITY
from jaxrace.sim.env import EnvConfig, RaceEnv

ENV = RaceEnv(EnvConfig())
PARAMS = ENV.default_params()


def test_circle_matches_the_closed_form():
    # On a circle the car settles where the grip left after cornering just balances drag and rolling.
    radius, n = 60.0, 400
    theta = jnp.linspace(0, 2 * jnp.pi, n, endpoint=False)
    xy = radius * jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)
    ds, kappa = reference._closed_geometry(xy)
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


@pytest.fixture(scope="module")
def generated():
    pool = tracks.generate_pool(jax.random.PRNGKey(42), 4, ENV.config.track)
    limits = jax.jit(jax.vmap(lambda t: reference.limit_lap_times(t, PARAMS)))(pool)
    expert = jax.jit(jax.vmap(lambda t: calibrate.flying_lap(ENV, PARAMS, t, 1.0, 1.0)))(pool)
    offsets = jax.jit(jax.vmap(reference.min_curvature_offsets))(pool)
    return pool, jax.tree_util.tree_map(np.asarray, limits), jax.tree_util.tree_map(np.asarray, expert), offsets


def test_min_curvature_line_is_faster_and_stays_on_the_road(generated):
    pool, limits, _, offsets = generated
    assert np.all(limits["min_curvature"] < limits["centreline"])
    assert np.all(np.abs(np.asarray(offsets)) <= ENV.config.track.half_width - 1.5 + 1e-4)


def test_nothing_beats_the_limit(generated):
    _, limits, expert, _ = generated
    assert np.all(expert["completed"])
    assert np.all(expert["lap_time"] > limits["centreline"])
    assert np.all(expert["lap_time"] < 1.3 * limits["min_curvature"])  # the expert is a fair baseline
