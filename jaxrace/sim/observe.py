"""What the strategist reads of the full environment: the numbers the lap-level strategist was trained on,
taken from a race in progress (the hierarchical race and joint training read the same)."""

from __future__ import annotations

import jax.numpy as jnp

LAP_REFERENCE_SPEED = 25.0  # m/s: a lap of length L "should" take L / 25 s (the scale of the lap-time input)


def strategist_obs(state, num_laps: int, reference):
    """(C, 6): what the lap-level strategist was trained on, read on track: fuel, tire, laps left / laps, and
    the fuel and wear of a lap as measured since the reference point (the last decision or stop), per metre
    times the lap length; then the driver's last lap time over L / LAP_REFERENCE_SPEED (0 before the first
    lap). A strategist trained without the rates reads the first 3, the lap-level one the first 5."""
    return observe_levels(state.res.fuel, state.res.tire, state.race.laps_done, state.race.progress,
                          state.race.last_lap_time, state.track.length, num_laps, reference)


def observe_levels(fuel, tire, laps_done, progress, last_lap_time, length, num_laps: int, reference):
    """strategist_obs from the numbers themselves (e.g. a finished episode's, read from the step's info)."""
    laps_left = (num_laps - laps_done).astype(jnp.float32) / num_laps
    ref_fuel, ref_tire, ref_progress = reference
    metres = jnp.maximum(progress - ref_progress, 1.0)
    per_lap = length / metres
    fuel_rate = jnp.maximum(ref_fuel - fuel, 0.0) * per_lap
    tire_rate = jnp.maximum(ref_tire - tire, 0.0) * per_lap
    pace = last_lap_time / (length / LAP_REFERENCE_SPEED)
    return jnp.stack([fuel, tire, laps_left, fuel_rate, tire_rate, pace], axis=-1)
