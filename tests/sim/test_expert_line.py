"""The scripted expert on a racing line: faster than on the centreline, still on the road, never past the limit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.race.evaluate import held_out_track
from jaxrace.sim import expert, lap_timing, reference
from jaxrace.sim.env import EnvConfig, RaceEnv

ENV = RaceEnv(EnvConfig(num_cars=1, frame_size=0))
PARAMS = ENV.default_params()


@pytest.fixture(scope="module")
def laps():
    """(centreline lap, racing-line lap, min-curvature limit) on one held-out track, full and fresh."""

    def run(seed):
        track = held_out_track(seed, ENV.config.track)
        line = expert.racing_line(track, PARAMS, reference.min_curvature_offsets(track))
        centre = lap_timing.flying_lap(ENV, PARAMS, track, 1.0, 1.0)
        placed = lap_timing.place_before_line(ENV, track, PARAMS, line=line)
        fast = lap_timing.flying_lap(ENV, PARAMS, track, 1.0, 1.0, placed=placed)
        limit = reference.limit_lap_times(track, PARAMS, min_time_steps=0)["min_curvature"]
        return centre, fast, limit

    return jax.tree_util.tree_map(np.asarray, jax.jit(run)(1003))


def test_racing_line_expert_is_faster_stays_on_the_road_and_not_past_the_limit(laps):
    centre, fast, limit = laps
    assert bool(centre["completed"]) and bool(fast["completed"])
    assert float(fast["lap_time"]) < 0.92 * float(centre["lap_time"])  # measured: 16 % faster on tracks 1000-1019
    assert float(fast["lap_time"]) > float(limit)


def test_placing_on_a_line_puts_the_car_on_it_pointing_along_it():
    track = held_out_track(1003, ENV.config.track)
    offsets = jnp.full((track.num_points,), 2.0)  # a line 2 m left of the centreline
    line = expert.Line(offsets=offsets, speed=jnp.full((track.num_points,), 10.0))
    state, profile = lap_timing.place_before_line(ENV, track, PARAMS, line=line)
    assert profile is line and float(state.car.speed[0]) == pytest.approx(10.0)
    assert float(state.race.lateral[0]) == pytest.approx(2.0, abs=0.05)


def test_a_sight_limited_plan_can_shed_its_speed_within_sight_and_stays_feasible():
    """sight caps the plan at what the car can shed within that distance to the lap's slowest corner; a cap
    lowers speeds, never raises them, and keeps every braking step within the planned deceleration."""
    track = held_out_track(1000, ENV.config.track)
    offsets = reference.min_curvature_offsets(track, 3.0)
    free = expert.racing_line(track, PARAMS, offsets, brake_scale=0.7).speed
    capped = expert.racing_line(track, PARAMS, offsets, brake_scale=0.7, sight=60.0).speed
    free, capped = np.asarray(free), np.asarray(capped)
    car = PARAMS.car
    mass = car.mass + PARAMS.resources.fuel_mass
    grip = car.mu * 0.92 * np.asarray(track.friction) * 9.81
    dec = 0.7 * min(car.max_brake_force / mass, grip.min())
    cap = np.sqrt(free.min() ** 2 + 2 * dec * 60.0)
    assert np.all(capped <= free + 1e-4)
    assert capped.max() <= cap + 1e-3 and capped.max() < free.max()  # the long straight into turn 1 is capped
    np.testing.assert_allclose(capped[free < cap - 1e-3], free[free < cap - 1e-3], rtol=1e-6)
    ds, _ = expert.line_geometry(track, offsets)
    # from every point the next is reachable with the planned braking (drag only helps)
    drop = capped**2 - np.roll(capped, -1) ** 2
    assert np.all(drop <= 2 * np.asarray(ds) * (0.7 * car.max_brake_force / mass + car.drag * capped**2 / mass) + 1e-3)
