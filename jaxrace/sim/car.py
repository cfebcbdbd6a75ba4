"""Kinematic bicycle model with a friction circle.

The tyres can deliver at most mu*g of combined acceleration. Cornering takes its share first (up to the limit);
what is left of the circle caps traction and braking. When the steering asks for more lateral acceleration than
the grip allows, the yaw rate is cut to what the grip can hold (the car understeers onto a wider arc) and the
excess is reported as `slide`, which wears the tyres faster. Drag and rolling resistance act outside the circle.
SI units: m, s, m/s, kg, N, W.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

GRAVITY = 9.81


@struct.dataclass
class CarParams:
    wheelbase: float = 2.6  # m
    max_steer: float = 0.45  # rad at steer = +-1
    mass: float = 720.0  # kg, car and driver without fuel
    max_power: float = 240e3  # W at the wheels
    max_drive_force: float = 12e3  # N, traction-side cap at low speed
    max_brake_force: float = 20e3  # N
    drag: float = 0.75  # N/(m/s)^2 = 0.5 * rho * Cd * A
    rolling: float = 0.015  # rolling resistance coefficient
    mu: float = 1.5  # road grip on fresh tyres
    grass_grip: float = 0.55  # grip multiplier on grass
    grass_rolling: float = 0.12  # extra rolling resistance on grass
    top_speed: float = 90.0  # m/s, numerical safety cap
    # Speed-sensitive steering: 0 = a fixed ratio (full lock = max_steer at any speed). > 0: full lock at speed
    # v is the wheel angle whose steady arc asks steer_grip x the road grip (never more than max_steer), so the
    # command keeps its resolution at speed, where a fixed ratio spends the whole grip within ~7 % of the range.
    steer_grip: float = 0.0


@struct.dataclass
class CarState:
    x: jax.Array  # (C,) m
    y: jax.Array  # (C,) m
    yaw: jax.Array  # (C,) rad
    speed: jax.Array  # (C,) m/s, along the heading, >= 0 (no reverse gear, as CarRacing)
    steer: jax.Array  # (C,) wheel angle, rad
    slide: jax.Array  # (C,) friction demand beyond the limit, as a fraction of it (0 = within grip)


@struct.dataclass
class Telemetry:
    """What the resource model needs from one physics step."""

    drive_power: jax.Array  # (C,) W, positive tractive power delivered
    tyre_power: jax.Array  # (C,) W, |tyre force| * speed (friction work rate)
    accel_long: jax.Array  # (C,) m/s^2 applied by the tyres
    accel_lat: jax.Array  # (C,) m/s^2 applied by the tyres


def wheel_angle_limit(speed, params: CarParams):
    """Wheel angle (rad) at full lock for a car at `speed` (see CarParams.steer_grip)."""
    at_grip = jnp.arctan(params.steer_grip * params.mu * GRAVITY * params.wheelbase / jnp.maximum(speed, 1e-3) ** 2)
    return jnp.where(params.steer_grip > 0, jnp.minimum(params.max_steer, at_grip), params.max_steer)


def init_car(x, y, yaw) -> CarState:
    zeros = jnp.zeros_like(x)
    return CarState(x=x, y=y, yaw=yaw, speed=zeros, steer=zeros, slide=zeros)


def step_car(
    car: CarState,
    steer,
    throttle,
    brake,
    *,
    grip,
    mass,
    drive_enabled,
    on_grass,
    params: CarParams,
    dt,
):
    """One explicit step. `grip` is the effective mu (tyre wear, surface); all inputs are (C,)."""
    v = car.speed
    delta = steer * wheel_angle_limit(v, params)
    tan_delta = jnp.tan(delta)
    beta = jnp.arctan(0.5 * tan_delta)  # slip angle at the centre of mass, rear axle at half wheelbase
    yaw_rate_wanted = v * jnp.cos(beta) * tan_delta / params.wheelbase
    lat_wanted = v * yaw_rate_wanted

    limit = grip * GRAVITY
    drive_force = throttle * jnp.minimum(params.max_drive_force, params.max_power / jnp.maximum(v, 1.0))
    drive_force = drive_force * drive_enabled
    brake_force = brake * params.max_brake_force * (v > 0.0)
    long_wanted = (drive_force - brake_force) / mass

    lat = jnp.clip(lat_wanted, -limit, limit)
    long_room = jnp.sqrt(jnp.maximum(limit**2 - lat**2, 0.0))
    long = jnp.clip(long_wanted, -long_room, long_room)
    demand = jnp.sqrt(lat_wanted**2 + long_wanted**2)
    slide = jnp.maximum(demand / jnp.maximum(limit, 1e-6) - 1.0, 0.0)

    # Understeer: keep the share of the wanted yaw rate that the lateral grip can hold.
    hold = jnp.where(jnp.abs(lat_wanted) > 1e-9, lat / jnp.where(lat_wanted == 0, 1.0, lat_wanted), 1.0)
    yaw_rate = yaw_rate_wanted * hold

    rolling = params.rolling + params.grass_rolling * on_grass
    resist = params.drag * v**2 / mass + rolling * GRAVITY * (v > 0.0)
    # Braking and resistance stop the car; they never push it backwards.
    new_v = jnp.clip(v + (long - resist) * dt, 0.0, params.top_speed)
    mean_v = 0.5 * (v + new_v)
    yaw = car.yaw + yaw_rate * dt
    heading = 0.5 * (car.yaw + yaw) + beta
    new_car = CarState(
        x=car.x + mean_v * jnp.cos(heading) * dt,
        y=car.y + mean_v * jnp.sin(heading) * dt,
        yaw=(yaw + jnp.pi) % (2 * jnp.pi) - jnp.pi,
        speed=new_v,
        steer=delta,
        slide=slide,
    )
    tele = Telemetry(
        drive_power=jnp.maximum(long, 0.0) * mass * mean_v,
        tyre_power=jnp.sqrt(long**2 + lat**2) * mass * mean_v,
        accel_long=long,
        accel_lat=lat,
    )
    return new_car, tele
