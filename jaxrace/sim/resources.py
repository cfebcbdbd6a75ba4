"""Fuel and tyres, in two modes.

`physical` (default): fuel burns with the positive tractive energy the engine delivers (plus a small idle
flow); tyres wear with friction work (|tyre force| x distance), faster while sliding. Grip falls slowly with
wear, then drops over a cliff; fuel is mass; an empty tank gives no drive force.

`paper`: the source paper's constant depletion, `level -= rate / FPS` every step, with the rate fixed or drawn
per car from U(lo, hi) at reset, and no effect on the car.

Levels are fractions in [0, 1]: fuel 1 = full tank, tire 1 = fresh set.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

MODES = ("physical", "paper")


@struct.dataclass
class ResourceParams:
    fuel_mass: float = 80.0  # kg in a full tank
    fuel_per_mj: float = 0.06  # tank fraction per MJ of tractive energy
    idle_burn: float = 2e-4  # tank fraction per second, engine running
    wear_per_mj: float = 0.014  # tire fraction per MJ of friction work
    slide_wear: float = 4.0  # wear multiplier per unit of slide (demand beyond grip)
    grip_fade: float = 0.12  # grip lost linearly from fresh to fully worn
    cliff_drop: float = 0.35  # extra grip lost past the cliff
    cliff_at: float = 0.2  # tire level where the cliff is
    cliff_width: float = 0.04
    # paper mode: per-second depletion rates drawn per car at reset from U(lo, hi)
    paper_fuel_rate_lo: float = 0.02
    paper_fuel_rate_hi: float = 0.1
    paper_tire_rate_lo: float = 0.02
    paper_tire_rate_hi: float = 0.1


@struct.dataclass
class Resources:
    fuel: jax.Array  # (C,) in [0, 1]
    tire: jax.Array  # (C,) in [0, 1]
    fuel_rate: jax.Array  # (C,) per second (paper mode)
    tire_rate: jax.Array  # (C,) per second (paper mode)


def init_resources(key, num_cars: int, params: ResourceParams) -> Resources:
    k_f, k_t = jax.random.split(key)
    fuel_rate = jax.random.uniform(
        k_f, (num_cars,), minval=params.paper_fuel_rate_lo, maxval=params.paper_fuel_rate_hi
    )
    tire_rate = jax.random.uniform(
        k_t, (num_cars,), minval=params.paper_tire_rate_lo, maxval=params.paper_tire_rate_hi
    )
    ones = jnp.ones(num_cars)
    return Resources(fuel=ones, tire=ones, fuel_rate=fuel_rate, tire_rate=tire_rate)


def grip_factor(tire, params: ResourceParams):
    """Grip multiplier from tire level: 1 on a fresh set, a gentle fade, then a cliff."""
    cliff = jax.nn.sigmoid((params.cliff_at - tire) / params.cliff_width)
    fresh_cliff = jax.nn.sigmoid((params.cliff_at - 1.0) / params.cliff_width)
    return 1.0 - params.grip_fade * (1.0 - tire) - params.cliff_drop * (cliff - fresh_cliff)


def car_effects(res: Resources, mode: str, car_mass, params: ResourceParams):
    """(grip multiplier, total mass, drive enabled) that the resources impose on the car."""
    if mode == "paper":
        ones = jnp.ones_like(res.fuel)
        return ones, car_mass + params.fuel_mass * ones, ones
    grip = grip_factor(res.tire, params)
    mass = car_mass + params.fuel_mass * res.fuel
    drive = (res.fuel > 0.0).astype(res.fuel.dtype)
    return grip, mass, drive


def deplete(res: Resources, mode: str, drive_power, tyre_power, slide, dt, params: ResourceParams):
    """Resources after one step of driving."""
    if mode == "paper":
        fuel = res.fuel - res.fuel_rate * dt
        tire = res.tire - res.tire_rate * dt
    else:
        burn = params.fuel_per_mj * drive_power * 1e-6 * dt + params.idle_burn * dt * (res.fuel > 0)
        wear = params.wear_per_mj * tyre_power * 1e-6 * dt * (1.0 + params.slide_wear * slide)
        fuel = res.fuel - burn
        tire = res.tire - wear
    return res.replace(fuel=jnp.clip(fuel, 0.0, 1.0), tire=jnp.clip(tire, 0.0, 1.0))


def refill(res: Resources, mask) -> Resources:
    """Pit service: fuel and tires back to 1 where mask is set."""
    return res.replace(fuel=jnp.where(mask, 1.0, res.fuel), tire=jnp.where(mask, 1.0, res.tire))
