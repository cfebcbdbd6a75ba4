"""Procedural closed race tracks, generated from a key inside jit.

CarRacing-style: random checkpoints on a rough circle, joined by straight segments, then the corners are
rounded by a Gaussian smoothing along arc length (so straights stay straight and corners are as sharp as the
smoothing allows). Everything is fixed-size so the generator jits and vmaps. Several candidates are drawn per
key and the first one that passes the geometric checks (corner radius, no two parts of the road closer than a
grass gap, length range) is kept; `Track.valid` says whether any did.

The start/finish line is placed at the end of the straightest stretch, and the pit section is the span of arc
length just before it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct


@dataclass(frozen=True)
class TrackConfig:
    """Static (hashable) track shape settings: changing them changes array shapes or the generator."""

    num_points: int = 256  # centreline samples, uniform in arc length
    num_checkpoints: int = 12  # as CarRacing
    radius: float = 190.0  # m, checkpoint radius scale
    half_width: float = 7.0  # m, half the road width (CarRacing: 40/6 = 6.7)
    smoothing: float = 9.0  # m, Gaussian sigma used to round the polygon corners
    min_turn_radius: float = 11.0  # m, tighter corners are rejected
    grass_gap: float = 6.0  # m of grass at least between two unrelated parts of the road
    min_length: float = 450.0  # m
    max_length: float = 1400.0  # m
    pit_length: float = 90.0  # m, length of the pit section
    pit_gap: float = 15.0  # m between the end of the pit section and the start/finish line
    num_friction_zones: int = 0  # low-grip patches ("varying friction"); 0 = off
    num_obstacles: int = 0  # static round obstacles on the road; 0 = off
    num_candidates: int = 12  # candidates drawn per key; the first valid one is kept
    dense_points: int = 1024  # polygon samples used for smoothing

    def __post_init__(self):
        for name in ("num_points", "num_checkpoints", "num_candidates", "dense_points"):
            if getattr(self, name) < (3 if name != "num_candidates" else 1):
                raise ValueError(f"TrackConfig.{name} is too small: {getattr(self, name)}")
        for name in ("num_friction_zones", "num_obstacles"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrackConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("radius", "half_width", "smoothing", "pit_length", "min_turn_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TrackConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.pit_gap < 0:
            raise ValueError(f"TrackConfig.pit_gap must be >= 0, got {self.pit_gap}")
        if self.pit_length + self.pit_gap >= self.min_length / 2:
            raise ValueError("TrackConfig.pit_length + pit_gap must be well under half of min_length")


@struct.dataclass
class Track:
    """One closed track. Index 0 is the start/finish line; the car runs towards increasing index (CCW)."""

    xy: jax.Array  # (N, 2) centreline, m
    heading: jax.Array  # (N,) direction of travel, rad
    curvature: jax.Array  # (N,) signed, 1/m (positive = left turn)
    s: jax.Array  # (N,) arc length at each point, m (s[0] = 0)
    length: jax.Array  # () lap length, m
    half_width: jax.Array  # (N,) m
    friction: jax.Array  # (N,) grip multiplier of the road surface (1 = normal)
    pit_start: jax.Array  # () arc length where the pit section begins
    pit_end: jax.Array  # () arc length where it ends
    pit_box: jax.Array  # () arc length of the pit box, where a stop is served
    obstacles: jax.Array  # (M, 3) x, y, radius
    valid: jax.Array  # () bool: the geometric checks passed

    @property
    def num_points(self) -> int:
        return self.xy.shape[-2]


def _wrap_angle(a):
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def _closed_polygon(key, cfg: TrackConfig):
    """Checkpoints on a rough circle (sorted by angle, so the polygon is star-shaped and simple)."""
    k_ang, k_rad = jax.random.split(key)
    c = cfg.num_checkpoints
    jitter = jax.random.uniform(k_ang, (c,), minval=0.1, maxval=0.9)
    angle = 2 * jnp.pi * (jnp.arange(c) + jitter) / c
    radius = cfg.radius * jax.random.uniform(k_rad, (c,), minval=1.0 / 3.0, maxval=1.0)
    return jnp.stack([radius * jnp.cos(angle), radius * jnp.sin(angle)], axis=-1)


def _resample_closed(points, n):
    """Resample a closed polyline to n points uniform in arc length."""
    nxt = jnp.roll(points, -1, axis=0)
    seg = nxt - points
    seg_len = jnp.linalg.norm(seg, axis=-1)
    cum = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg_len)])
    total = cum[-1]
    t = jnp.arange(n) * total / n
    idx = jnp.clip(jnp.searchsorted(cum, t, side="right") - 1, 0, points.shape[0] - 1)
    frac = (t - cum[idx]) / jnp.maximum(seg_len[idx], 1e-9)
    return points[idx] + frac[:, None] * seg[idx], total


def _smooth_closed(points, sigma_samples):
    """Periodic Gaussian smoothing via FFT (exact circular convolution)."""
    m = points.shape[0]
    f = jnp.fft.fftfreq(m)
    gain = jnp.exp(-2.0 * (jnp.pi * f * sigma_samples) ** 2)
    return jnp.real(jnp.fft.ifft(jnp.fft.fft(points, axis=0) * gain[:, None], axis=0))


def _geometry(xy):
    """Heading, curvature and arc length of a closed, uniformly sampled centreline."""
    n = xy.shape[0]
    seg = jnp.roll(xy, -1, axis=0) - xy
    ds = jnp.linalg.norm(seg, axis=-1)
    length = jnp.sum(ds)
    central = jnp.roll(xy, -1, axis=0) - jnp.roll(xy, 1, axis=0)
    heading = jnp.arctan2(central[:, 1], central[:, 0])
    dh = _wrap_angle(jnp.roll(heading, -1) - jnp.roll(heading, 1))
    curvature = dh / (2.0 * length / n)
    s = jnp.concatenate([jnp.zeros(1), jnp.cumsum(ds)[:-1]])
    return heading, curvature, s, length


def _checks(xy, cfg: TrackConfig):
    """Corner radius, clearance between unrelated parts of the road, and lap length."""
    _, curvature, s, length = _geometry(xy)
    corners_ok = jnp.max(jnp.abs(curvature)) <= 1.0 / cfg.min_turn_radius
    diff = xy[:, None, :] - xy[None, :, :]
    dist = jnp.sqrt(jnp.sum(diff**2, axis=-1) + 1e-9)
    arc = jnp.abs(s[:, None] - s[None, :])
    arc = jnp.minimum(arc, length - arc)
    unrelated = arc > 1.5 * jnp.pi * (cfg.half_width + cfg.grass_gap)
    clearance_ok = jnp.all(jnp.where(unrelated, dist >= 2 * cfg.half_width + cfg.grass_gap, True))
    length_ok = (length >= cfg.min_length) & (length <= cfg.max_length)
    return corners_ok & clearance_ok & length_ok


# Corners too sharp after the base smoothing are rounded more, rather than the whole layout being dropped.
SMOOTHING_STEPS = (1.0, 1.5, 2.2, 3.2)


def _candidate(key, cfg: TrackConfig):
    poly = _closed_polygon(key, cfg)
    dense, perimeter = _resample_closed(poly, cfg.dense_points)
    spacing = perimeter / cfg.dense_points
    xys, oks = [], []
    for factor in SMOOTHING_STEPS:
        smooth = _smooth_closed(dense, factor * cfg.smoothing / spacing)
        xy, _ = _resample_closed(smooth, cfg.num_points)
        xys.append(xy)
        oks.append(_checks(xy, cfg))
    xys, oks = jnp.stack(xys), jnp.stack(oks)
    pick = jnp.argmax(oks)  # least smoothing that passes
    return xys[pick], oks[pick]


def _place_start(xy, cfg: TrackConfig):
    """Roll the centreline so index 0 ends the straightest stretch (the pit straight)."""
    n = xy.shape[0]
    _, curvature, _, length = _geometry(xy)
    window = jnp.ceil((cfg.pit_length + cfg.pit_gap) / (length / n)).astype(jnp.int32)
    ahead = 3  # a few points after the line too, so the line is not on a corner entry
    idx = jnp.arange(n)
    offsets = jnp.arange(n) - n // 2  # candidate window members relative to the start index
    bend = jnp.abs(curvature)[(idx[:, None] + offsets[None, :]) % n]
    member = (offsets[None, :] > -window) & (offsets[None, :] <= ahead)
    cost = jnp.sum(jnp.where(member, bend, 0.0), axis=1)
    start = jnp.argmin(cost)
    return jnp.roll(xy, -start, axis=0)


def _friction_zones(key, s, length, cfg: TrackConfig):
    n = s.shape[0]
    if cfg.num_friction_zones == 0:
        return jnp.ones(n)
    k_c, k_l, k_f = jax.random.split(key, 3)
    z = cfg.num_friction_zones
    centre = jax.random.uniform(k_c, (z,), minval=0.1, maxval=0.75) * length  # keep clear of the pit
    half = 0.5 * jax.random.uniform(k_l, (z,), minval=30.0, maxval=80.0)
    factor = jax.random.uniform(k_f, (z,), minval=0.45, maxval=0.75)
    inside = jnp.abs(s[:, None] - centre[None, :]) <= half[None, :]
    return jnp.min(jnp.where(inside, factor[None, :], 1.0), axis=1)


def _obstacles(key, xy, heading, s, length, cfg: TrackConfig):
    m = cfg.num_obstacles
    if m == 0:
        return jnp.zeros((0, 3))
    k_s, k_d, k_r = jax.random.split(key, 3)
    at = jax.random.uniform(k_s, (m,), minval=0.1, maxval=0.75) * length
    i = jnp.clip(jnp.searchsorted(s, at) - 1, 0, s.shape[0] - 1)
    lateral = jax.random.uniform(k_d, (m,), minval=-0.6, maxval=0.6) * cfg.half_width
    normal = jnp.stack([-jnp.sin(heading[i]), jnp.cos(heading[i])], axis=-1)
    pos = xy[i] + lateral[:, None] * normal
    radius = jax.random.uniform(k_r, (m,), minval=0.8, maxval=1.5)
    return jnp.concatenate([pos, radius[:, None]], axis=-1)


def generate(key: jax.Array, cfg: TrackConfig = TrackConfig()) -> Track:
    """A track from a key. Pure: the same key and config always give the same track."""
    k_cand, k_fric, k_obs = jax.random.split(key, 3)
    keys = jax.random.split(k_cand, cfg.num_candidates)
    xys, ok = jax.vmap(lambda k: _candidate(k, cfg))(keys)
    pick = jnp.argmax(ok)  # first valid candidate (0 if none is)
    xy = _place_start(xys[pick], cfg)
    heading, curvature, s, length = _geometry(xy)
    n = cfg.num_points
    pit_end = length - cfg.pit_gap
    pit_start = pit_end - cfg.pit_length
    return Track(
        xy=xy,
        heading=heading,
        curvature=curvature,
        s=s,
        length=length,
        half_width=jnp.full((n,), cfg.half_width),
        friction=_friction_zones(k_fric, s, length, cfg),
        pit_start=pit_start,
        pit_end=pit_end,
        pit_box=0.5 * (pit_start + pit_end),
        obstacles=_obstacles(k_obs, xy, heading, s, length, cfg),
        valid=ok[pick],
    )


def generate_pool(key: jax.Array, size: int, cfg: TrackConfig = TrackConfig()) -> Track:
    """`size` tracks stacked on a leading axis (for cheap resets inside training)."""
    return jax.vmap(lambda k: generate(k, cfg))(jax.random.split(key, size))


def point_at(track: Track, s_query):
    """Centreline position, heading and point index at arc length s (wrapped to the lap)."""
    s_query = jnp.mod(s_query, track.length)
    n = track.num_points
    i = jnp.clip(jnp.searchsorted(track.s, s_query, side="right") - 1, 0, n - 1)
    j = (i + 1) % n
    seg_len = jnp.where(j == 0, track.length - track.s[i], track.s[j] - track.s[i])
    frac = (s_query - track.s[i]) / jnp.maximum(seg_len, 1e-9)
    xy = track.xy[i] + frac[..., None] * (track.xy[j] - track.xy[i])
    heading = track.heading[i] + frac * _wrap_angle(track.heading[j] - track.heading[i])
    return xy, heading, i


def curvature_at(track: Track, s_query):
    """Curvature linearly interpolated at arc length s (wrapped)."""
    s_query = jnp.mod(s_query, track.length)
    n = track.num_points
    pos = s_query / track.length * n
    i = jnp.floor(pos).astype(jnp.int32) % n
    frac = pos - jnp.floor(pos)
    return (1 - frac) * track.curvature[i] + frac * track.curvature[(i + 1) % n]


def project(track: Track, xy, near=None, window: int = 6):
    """Project a point onto the centreline.

    Returns (s, lateral, index, segment_heading): arc length of the foot point, signed lateral offset (left
    positive), the nearest point's index and the direction of the segment used. With `near` (the previous
    step's index) only `window` points either side are searched: a car moves far less than that per step,
    and it keeps the cost flat in the track resolution. Without it, all points are searched.
    """
    n = track.num_points
    if near is None:
        d2 = jnp.sum((track.xy - xy) ** 2, axis=-1)
        i = jnp.argmin(d2)
    else:
        cand = (near + jnp.arange(-window, window + 1)) % n
        pts = track.xy[cand]
        d2 = (pts[:, 0] - xy[0]) ** 2 + (pts[:, 1] - xy[1]) ** 2
        i = cand[jnp.argmin(d2)]

    def on_segment(a_idx):
        b_idx = (a_idx + 1) % n
        a, b = track.xy[a_idx], track.xy[b_idx]
        ab = b - a
        seg_len2 = jnp.maximum(jnp.sum(ab**2), 1e-9)
        t = jnp.clip(jnp.dot(xy - a, ab) / seg_len2, 0.0, 1.0)
        foot = a + t * ab
        rel = xy - foot
        dist2 = jnp.sum(rel**2)
        cross = ab[0] * rel[1] - ab[1] * rel[0]
        lateral = jnp.sign(cross) * jnp.sqrt(dist2)
        s = track.s[a_idx] + t * jnp.sqrt(seg_len2)
        return s, lateral, dist2, jnp.arctan2(ab[1], ab[0])

    prev = (i - 1) % n
    s0, l0, d0, h0 = on_segment(prev)
    s1, l1, d1, h1 = on_segment(i)
    use_next = d1 <= d0
    s = jnp.where(use_next, s1, s0)
    lateral = jnp.where(use_next, l1, l0)
    heading = jnp.where(use_next, h1, h0)
    return jnp.mod(s, track.length), lateral, i, heading
