"""A scripted expert driver: pure pursuit on the centreline, or on a racing line, with a forward-backward speed
profile.

Used by tests, calibration, GIFs and as a baseline. The speed profile is the classic three-pass construction:
the cornering limit sqrt(mu g / |k|) at each point, then a forward pass capping speed by what the engine and the
friction circle left over can add, then a backward pass capping it by what the brakes can take off, both
around the closed lap twice so the start is consistent with the end.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxrace.sim import reference, resources
from jaxrace.sim import track as tracks
from jaxrace.sim.car import GRAVITY, wheel_angle_limit
from jaxrace.sim.race import safety_car_out


@struct.dataclass
class Line:
    """A line to drive: lateral offsets from the centreline at each centreline point (m, left positive) and the
    speed to aim for there (m/s). The expert follows it when given one instead of a centreline speed profile."""

    offsets: jax.Array
    speed: jax.Array


def line_geometry(track: tracks.Track, offsets):
    """(ds, |kappa|) of the closed line through the centreline points moved by `offsets` along the normals:
    ds[i] from point i to i + 1, curvature from the turning angle at each point."""
    ds, kappa = reference.closed_geometry(reference.line_xy(track, offsets))
    return ds, jnp.abs(kappa)


def racing_line(track: tracks.Track, params, offsets, mu_scale: float = 1.0, margin: float = 0.92,
                brake_scale: float = 1.0, sight: float | None = None) -> Line:
    """The expert's Line on given offsets (e.g. a minimum-curvature line): its own speed profile on that
    line's geometry."""
    ds, kappa = line_geometry(track, offsets)
    return Line(offsets=offsets, speed=speed_profile(track, params, mu_scale, margin, ds=ds, kappa=kappa,
                                                     brake_scale=brake_scale, sight=sight))


def speed_profile(track: tracks.Track, params, mu_scale: float = 1.0, margin: float = 0.92, ds=None, kappa=None,
                  brake_scale: float = 1.0, sight: float | None = None):
    """Speed (m/s) the expert aims for at each centreline point, with fresh tires and a full tank. ds, kappa:
    another line's step lengths (N,) and |curvature| (N,) through the same points (default: the centreline's).
    brake_scale: the share of the braking the car can do that the profile plans with (< 1 brakes earlier and
    gentler, leaving a late braker room to catch up).
    sight: metres of road the driver sees ahead (None: all of it). A driver that cannot see the corner it must
    brake for drives no faster than it can slow, within that distance, to the speed of the lap's slowest
    corner: a speed cap sqrt(v_min^2 + 2 a sight) with a the planned straight-line braking."""
    car, res = params.car, params.resources
    n = track.num_points
    ds = jnp.full((n,), track.length / n) if ds is None else ds
    mass = car.mass + res.fuel_mass
    grip = car.mu * mu_scale * margin * track.friction * GRAVITY
    kappa = jnp.abs(track.curvature) if kappa is None else kappa
    v_corner = jnp.minimum(jnp.sqrt(grip / jnp.maximum(kappa, 1e-6)), car.top_speed)

    def room(v, i):
        lat = v**2 * kappa[i]
        return jnp.sqrt(jnp.maximum(grip[i] ** 2 - lat**2, 0.0))

    def forward(v, i):
        drive = jnp.minimum(car.max_drive_force, car.max_power / jnp.maximum(v, 1.0)) / mass
        acc = jnp.minimum(drive, room(v, i)) - car.drag * v**2 / mass
        v_next = jnp.minimum(jnp.sqrt(jnp.maximum(v**2 + 2 * acc * ds[i], 0.0)), v_corner[(i + 1) % n])
        return v_next, v_next

    def backward(v_next, i):
        dec = brake_scale * jnp.minimum(car.max_brake_force / mass, room(v_next, i)) + car.drag * v_next**2 / mass
        v_here = jnp.minimum(jnp.sqrt(v_next**2 + 2 * dec * ds[i]), v_fb[i])
        return v_here, v_here

    idx = jnp.arange(2 * n) % n
    _, fwd = jax.lax.scan(forward, v_corner[0] * 0.0, idx)
    fwd = jnp.roll(fwd[n:], 1)  # fwd[k] is the speed at point k+1
    v_fb = jnp.minimum(fwd, v_corner)
    _, bwd = jax.lax.scan(backward, v_fb[0], idx[::-1])
    bwd = bwd[::-1][:n]
    profile = jnp.minimum(v_fb, bwd)
    if sight is None:
        return profile
    # Capping every point at one speed keeps the profile's braking feasible (a capped point ahead is never
    # slower than any point behind it); straight-line braking on the least grip of the lap, drag left out.
    dec = brake_scale * jnp.minimum(car.max_brake_force / mass, jnp.min(grip))
    return jnp.minimum(profile, jnp.sqrt(jnp.min(profile) ** 2 + 2.0 * dec * sight))


def expert_action(state, params, profile, box=None, pace: float = 1.0, resource_mode: str = "physical",
                  pedal_band: float = 2.0):
    """(C, 4) actions for every car from the expert: steer, throttle, brake, box.

    profile: the centreline speed profile (N,) (`speed_profile`), or a `Line`: then the pure-pursuit target
    lies on that line, and the speed is the line's (off it, near the pit when a stop is due: the centreline).
    Pace scales the target speed; worn tires lower it (in `physical` mode, where wear changes grip).
    pedal_band: m/s of speed error for full throttle (brake: 1.5x that). A wider band gives smoother pedals,
    which a pixel student imitates more easily than near bang-bang ones.
    """
    track, car, race = state.track, state.car, state.race
    line = profile if isinstance(profile, Line) else None
    speed = profile if line is None else line.speed
    slow_for_pit = race.in_pit_lane | (race.box_pending & _near_pit(track, race.s))
    v = car.speed
    look = jnp.clip(0.4 * v, 6.0, 22.0)
    target, heading, index = tracks.point_at(track, race.s + look)
    if line is not None:
        offset = jnp.where(slow_for_pit, 0.0, line.offsets[index])
        target = target + offset[..., None] * jnp.stack([-jnp.sin(heading), jnp.cos(heading)], axis=-1)
    dx, dy = target[:, 0] - car.x, target[:, 1] - car.y
    alpha = jnp.arctan2(dy, dx) - car.yaw
    alpha = (alpha + jnp.pi) % (2 * jnp.pi) - jnp.pi
    delta = jnp.arctan2(2.0 * params.car.wheelbase * jnp.sin(alpha), look)
    steer = jnp.clip(delta / wheel_angle_limit(v, params.car), -1.0, 1.0)

    grip, _, _ = resources.car_effects(state.res, resource_mode, params.car.mass, params.resources)
    n = track.num_points
    i_ahead = (jnp.floor(jnp.mod(race.s + 0.25 * v + 2.0, track.length) / track.length * n).astype(jnp.int32)) % n
    v_target = speed[i_ahead] * jnp.sqrt(grip) * pace
    v_target = jnp.where(slow_for_pit, jnp.minimum(v_target, params.race.pit_speed), v_target)
    v_target = jnp.where(safety_car_out(race), jnp.minimum(v_target, params.race.sc_delta_speed - 1.0), v_target)
    err = v_target - v
    throttle = jnp.clip(err / pedal_band, 0.0, 1.0)
    brake = jnp.clip(-err / (1.5 * pedal_band), 0.0, 1.0)
    box = jnp.zeros_like(v) if box is None else jnp.broadcast_to(jnp.asarray(box, v.dtype), v.shape)
    return jnp.stack([steer, throttle, brake, box], axis=-1)


def _near_pit(track, s):
    """Within braking distance of the pit section entry (the expert slows to pit speed before the lane)."""
    to_entry = jnp.mod(track.pit_start - s, track.length)
    return to_entry < 60.0
