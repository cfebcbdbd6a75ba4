"""The jit rasteriser: a camera-aligned bird's-eye view around each car, with a HUD strip.

Two stages, so the per-step cost is a gather and a few array ops per pixel (Craftax style):

1. `build_texture` (once per track, at pool creation or reset): the static world — grass with a patchwork
   pattern, road, kerbs on sharp turns, the start/finish line, the pit section and its box, low-grip zones
   and obstacles — is rasterised into a square map of material ids (uint8, `texture_size`^2 texels). The road
   is splatted segment by segment: each centreline segment writes a small patch of texels, and a scatter-min
   over a key that packs (distance to the centreline, material) keeps the nearest segment's material.
2. `render_cars` (every step): for each car, the view's pixel grid, rotated with the car's heading, is mapped
   into texel indices (an affine map, so each coordinate is a row term plus a column term), the ids are gathered,
   the other cars are painted as rotated rectangles and the own car as a fixed sprite (it never moves in its own
   view), the HUD strip is drawn from per-column fill bounds, all as uint8 colour ids; one palette gather at the
   end makes the RGB frame.

Cost (64x64, one car, 1024 envs, jax 0.10.2 CPU, measured on the 2-core dev machine): ~90k frames per CPU-second
for the renderer alone, about half of it the texel gather and half the final palette gather. Every other way
tried to produce the (H, W, 3) uint8 layout (stacking channels, broadcasting, bit-packing then bitcasting,
pair palettes, planar then transpose) was 2-8x slower on XLA's CPU backend, and compositing cars on RGB arrays
was slower than on ids.

Outside the texture the map wraps around; the texture carries a grass margin wider than any view can reach
from where a car may still drive, so the wrap is never seen in practice. Nothing here branches on traced
values, and every shape is fixed by the static `RenderConfig` and `TrackConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxrace.sim.track import Track, TrackConfig

# Colour ids. The texture stores the static ones (< 16, they share a scatter key with a distance); cars and
# the HUD are composited as ids too, and one palette lookup at the end makes the colours (compositing on
# (H, W, 3) arrays is several times slower on XLA's CPU backend than on (H, W) ids).
GRASS_A, GRASS_B, GRASS_C, ROAD, ROAD_LOW_GRIP, PIT_ROAD, KERB_RED, KERB_WHITE = range(8)
LINE_WHITE, LINE_BLACK, PIT_WALL_BLUE, PIT_WALL_WHITE, PIT_BOX, OBSTACLE = range(8, 14)
OWN_CAR, OWN_NOSE, OTHER_CAR, OTHER_NOSE, HUD_BACK, HUD_EMPTY = range(14, 20)
HUD_FIELDS = ("fuel", "tire", "speed", "steer", "box", "backwards")
HUD_FILL = tuple(range(20, 20 + len(HUD_FIELDS)))  # fill colour id of each HUD field
# the tyre bar's fill shows the compound: soft, medium (the tire field's own colour), hard
TIRE_SOFT, TIRE_HARD = 20 + len(HUD_FIELDS), 21 + len(HUD_FIELDS)
TIRE_FILL = (TIRE_SOFT, HUD_FILL[HUD_FIELDS.index("tire")], TIRE_HARD)
SAFETY_CAR = 22 + len(HUD_FIELDS)  # the HUD's safety-car flag
PALETTE = np.array(
    [
        (92, 178, 92),  # GRASS_A
        (104, 204, 104),  # GRASS_B (CarRacing-like lighter patch)
        (84, 160, 84),  # GRASS_C
        (105, 105, 105),  # ROAD
        (96, 120, 168),  # ROAD_LOW_GRIP: blue-tinted, wet/icy patch
        (128, 128, 140),  # PIT_ROAD: lighter, for the pit section
        (210, 30, 30),  # KERB_RED
        (240, 240, 240),  # KERB_WHITE
        (250, 250, 250),  # LINE_WHITE
        (20, 20, 20),  # LINE_BLACK
        (40, 70, 200),  # PIT_WALL_BLUE
        (235, 235, 235),  # PIT_WALL_WHITE
        (245, 205, 20),  # PIT_BOX
        (70, 45, 25),  # OBSTACLE
        (220, 20, 20),  # OWN_CAR
        (255, 220, 60),  # OWN_NOSE
        (20, 60, 230),  # OTHER_CAR
        (240, 240, 240),  # OTHER_NOSE
        (0, 0, 0),  # HUD_BACK
        (55, 55, 55),  # HUD_EMPTY: the unfilled part of a bar
        (240, 170, 20),  # fuel
        (40, 200, 60),  # tire
        (230, 230, 230),  # speed
        (0, 200, 220),  # steering (from the centre)
        (230, 0, 230),  # box requested
        (255, 30, 30),  # driving backwards
        (235, 70, 160),  # TIRE_SOFT
        (235, 235, 255),  # TIRE_HARD
        (255, 210, 0),  # SAFETY_CAR
    ],
    dtype=np.uint8,
)
MATERIAL_BITS = 4  # static ids fit in 4 bits of the scatter key
assert OBSTACLE < 1 << MATERIAL_BITS
GRASS_IDS = (GRASS_A, GRASS_B, GRASS_C)

# World sizes, metres.
GRASS_CELL = 5.0  # patchwork cell: big enough to read at 64 px, small enough that motion shows
KERB_WIDTH = 1.4
KERB_CURVATURE = 1.0 / 45.0  # kerbs where the turn is tighter than this radius
KERB_STRIPE = 2.0
LINE_HALF = 1.0  # half length of the start/finish line along the road
LINE_CHECK = 1.0  # checker square size of the start/finish line
PIT_BOX_HALF = 3.0
PIT_STRIPE = 2.5
CAR_LENGTH = 4.4
CAR_WIDTH = 2.2
NOSE_FRACTION = 0.3  # front part of the car drawn in the nose colour (shows the heading of others)
CAR_ROW_FRACTION = 0.78  # default: the car sits this far down the view (CarRacing-like: lower middle)
# Grass beyond the track's bounding box: a car may be up to half_width + off_track_limit (~22 m) from the
# centreline before it is out, and a view reaches about 0.8 x view_metres from the car.
TEXTURE_MARGIN = 90.0


@dataclass(frozen=True)
class RenderConfig:
    """Static rendering settings (they fix shapes)."""

    frame_size: int = 64  # frames are frame_size x frame_size x 3 uint8
    view_metres: float = 48.0  # width of the view in metres (zoom)
    hud: bool = True  # bottom strip with fuel, tire, speed, steering, box and backwards indicators
    texture_size: int = 1024  # texels per side of the pre-rasterised track map (a power of two)
    # how far down the view the car sits (0 top, 1 bottom): lower sees further ahead at the same zoom
    car_row: float = CAR_ROW_FRACTION

    def __post_init__(self):
        if not isinstance(self.frame_size, int) or self.frame_size < 16:
            raise ValueError(f"RenderConfig.frame_size must be an integer >= 16, got {self.frame_size!r}")
        if not self.view_metres > 0:
            raise ValueError(f"RenderConfig.view_metres must be > 0, got {self.view_metres}")
        t = self.texture_size
        if not isinstance(t, int) or t < 64 or t & (t - 1):
            raise ValueError(f"RenderConfig.texture_size must be a power of two >= 64, got {t!r}")
        if not 0.5 <= self.car_row <= 0.95:
            raise ValueError(f"RenderConfig.car_row must be in [0.5, 0.95] (share of the view above the car), "
                             f"got {self.car_row}")

    @property
    def hud_rows(self) -> int:
        return max(4, round(self.frame_size / 8)) if self.hud else 0

    @property
    def view_rows(self) -> int:
        return self.frame_size - self.hud_rows

    @property
    def metres_per_pixel(self) -> float:
        return self.view_metres / self.frame_size


@struct.dataclass
class TrackTexture:
    """Material ids of one track's map (or a pool of them on a leading axis)."""

    ids: jax.Array  # (R, R) uint8; row = y, column = x
    origin: jax.Array  # (2,) world x, y of the corner of texel (0, 0)


def texel_metres(track_cfg: TrackConfig, cfg: RenderConfig) -> float:
    """Texel size: the same for every track of a config, so splat patch sizes are static."""
    return 2.0 * (track_cfg.radius + track_cfg.half_width + TEXTURE_MARGIN) / cfg.texture_size


# ---------------------------------------------------------------------------------------------------------
# Stage 1: the static track map


def _grass(ix, iy, texel):
    """Patchwork grass from a hash of the cell coordinates (three shades, irregular but deterministic)."""
    cx = jnp.floor(ix * texel / GRASS_CELL).astype(jnp.int32)
    cy = jnp.floor(iy * texel / GRASS_CELL).astype(jnp.int32)
    h = (cx * 73856093) ^ (cy * 19349663)
    h = (h ^ (h >> 13)) * 1274126177
    return jnp.asarray(GRASS_IDS, jnp.int32)[jnp.abs(h >> 7) % 3]


def _segment_materials(track: Track, p, k):
    """Distance to centreline segment k and the material there, for points p (..., 2)."""
    n = track.num_points
    k1 = (k + 1) % n
    a, b = track.xy[k], track.xy[k1]
    ab = b - a
    seg_len = jnp.sqrt(jnp.sum(ab**2) + 1e-12)
    rel = p - a
    t = jnp.clip((rel @ ab) / seg_len**2, 0.0, 1.0)
    foot = a + t[..., None] * ab
    off = p - foot
    dist = jnp.sqrt(jnp.sum(off**2, axis=-1) + 1e-12)
    lateral = jnp.sign(ab[0] * off[..., 1] - ab[1] * off[..., 0]) * dist
    s = track.s[k] + t * seg_len  # may reach track.length on the last segment
    hw = track.half_width[k] + t * (track.half_width[k1] - track.half_width[k])
    friction = track.friction[k] + t * (track.friction[k1] - track.friction[k])
    bend = jnp.maximum(jnp.abs(track.curvature[k]), jnp.abs(track.curvature[k1]))

    length = track.length
    to_line = (s + 0.5 * length) % length - 0.5 * length  # signed distance to the start/finish line
    in_pit = (s >= track.pit_start) & (s <= track.pit_end)
    on_road = dist < hw

    checker = (jnp.floor((to_line + LINE_HALF) / LINE_CHECK) + jnp.floor((lateral + hw) / LINE_CHECK)) % 2
    stripe = jnp.floor(s / KERB_STRIPE) % 2
    pit_stripe = jnp.floor(s / PIT_STRIPE) % 2
    road = jnp.where(friction < 0.999, ROAD_LOW_GRIP, ROAD)
    road = jnp.where(in_pit, PIT_ROAD, road)
    road = jnp.where(in_pit & (jnp.abs(s - track.pit_box) < PIT_BOX_HALF), PIT_BOX, road)
    road = jnp.where(jnp.abs(to_line) < LINE_HALF, jnp.where(checker == 0, LINE_WHITE, LINE_BLACK), road)
    edge = jnp.where(in_pit, jnp.where(pit_stripe == 0, PIT_WALL_BLUE, PIT_WALL_WHITE),
                     jnp.where(stripe == 0, KERB_RED, KERB_WHITE))
    has_edge = in_pit | (bend > KERB_CURVATURE)
    material = jnp.where(on_road, road, edge)
    written = on_road | (has_edge & (dist < hw + KERB_WIDTH))
    return dist, material, written


def build_texture(track: Track, track_cfg: TrackConfig, cfg: RenderConfig) -> TrackTexture:
    """Rasterise one track's static map. Pure and jittable; vmap it over a pool."""
    size = cfg.texture_size
    texel = texel_metres(track_cfg, cfg)
    lo, hi = jnp.min(track.xy, axis=0), jnp.max(track.xy, axis=0)
    origin = 0.5 * (lo + hi) - 0.5 * size * texel

    # Each segment owns a square patch around its midpoint, large enough to hold its road and kerbs.
    max_seg = track_cfg.max_length / track_cfg.num_points
    reach = 0.5 * max_seg + 1.25 * track_cfg.half_width + KERB_WIDTH + 1.0
    half = int(math.ceil(reach / texel)) + 1
    offsets = jnp.arange(-half, half + 1)
    n = track.num_points
    ks = jnp.arange(n)
    mid = 0.5 * (track.xy + jnp.roll(track.xy, -1, axis=0))
    centre = jnp.floor((mid - origin) / texel).astype(jnp.int32)  # (N, 2)
    ix = centre[:, 0, None, None] + offsets[None, None, :]  # (N, 1, P)
    iy = centre[:, 1, None, None] + offsets[None, :, None]  # (N, P, 1)
    ix, iy = jnp.broadcast_arrays(ix, iy)
    p = origin + (jnp.stack([ix, iy], axis=-1) + 0.5) * texel  # texel centres, (N, P, P, 2)
    dist, material, written = jax.vmap(lambda pk, k: _segment_materials(track, pk, k))(p, ks)
    # Nearest segment wins: the key orders by distance first, then carries the material in its low bits.
    key = (jnp.round(dist * 256).astype(jnp.int32) << MATERIAL_BITS) | material.astype(jnp.int32)
    big = jnp.iinfo(jnp.int32).max
    key = jnp.where(written, key, big)
    keys = jnp.full((size, size), big, jnp.int32).at[iy, ix].min(key, mode="drop")

    gy, gx = jnp.meshgrid(jnp.arange(size), jnp.arange(size), indexing="ij")
    ids = jnp.where(keys == big, _grass(gx, gy, texel), keys & ((1 << MATERIAL_BITS) - 1))
    if track.obstacles.shape[0] > 0:  # static obstacles are part of the map
        centres = origin + (jnp.stack([gx, gy], axis=-1) + 0.5) * texel
        d2 = jnp.sum((centres[:, :, None, :] - track.obstacles[None, None, :, :2]) ** 2, axis=-1)
        inside = jnp.any(d2 <= track.obstacles[None, None, :, 2] ** 2, axis=-1)
        ids = jnp.where(inside, OBSTACLE, ids)
    return TrackTexture(ids=ids.astype(jnp.uint8), origin=origin.astype(jnp.float32))


def build_textures(tracks_pool: Track, track_cfg: TrackConfig, cfg: RenderConfig) -> TrackTexture:
    """Maps for a pool of tracks (leading axis), one at a time so memory stays that of one build."""
    return jax.lax.map(lambda t: build_texture(t, track_cfg, cfg), tracks_pool)


# ---------------------------------------------------------------------------------------------------------
# Stage 2: per-step frames


@struct.dataclass
class HudValues:
    """What the HUD shows for each car; all (C,) and in natural ranges (clipped when drawn)."""

    fuel: jax.Array  # [0, 1]
    tire: jax.Array  # [0, 1]
    speed: jax.Array  # [0, 1] of full scale
    steer: jax.Array  # [-1, 1], left positive
    box: jax.Array  # bool, a stop is requested
    backwards: jax.Array  # bool, facing against the direction of the race
    compound: jax.Array | None = None  # int index into resources.COMPOUNDS (None: medium, the tire colour)
    safety_car: jax.Array | None = None  # bool: the strip's top row turns yellow (None: never)


def _camera_axes(cfg: RenderConfig):
    """Forward distance per view row and leftward distance per column from the car, metres (static)."""
    m = cfg.metres_per_pixel
    car_row = cfg.car_row * cfg.view_rows
    car_col = 0.5 * cfg.frame_size
    forward = (car_row - (np.arange(cfg.view_rows) + 0.5)) * m
    left = (car_col - (np.arange(cfg.frame_size) + 0.5)) * m
    return forward.astype(np.float32), left.astype(np.float32)


def _own_car_sprite(cfg: RenderConfig):
    """Static masks (body, nose) of the own car, which always sits at the same place pointing up."""
    forward, left = _camera_axes(cfg)
    f, l = forward[:, None], left[None, :]
    body = (np.abs(f) <= 0.5 * CAR_LENGTH) & (np.abs(l) <= 0.5 * CAR_WIDTH)
    nose = body & (f >= (0.5 - NOSE_FRACTION) * CAR_LENGTH)
    return body, nose


def own_car_pixels(cfg: RenderConfig) -> np.ndarray:
    """(rows, cols) of the own car's body pixels in every frame (for tests and overlays)."""
    return np.argwhere(_own_car_sprite(cfg)[0])


def _hud_layout(width: int):
    """Static per-column layout of the HUD: which field a column shows and its bar's [start, width)."""
    # Relative widths: fuel, tire, speed, steer, box, backwards; separated by gaps.
    bars = np.array([11, 11, 11, 12, 4, 4], float)
    gaps = np.array([1, 2, 2, 2, 2, 2, 1], float)
    scale = width / (bars.sum() + gaps.sum())
    edges, x = [], gaps[0] * scale
    for i, w in enumerate(bars):
        start, stop = int(round(x)), int(round(x + w * scale))
        edges.append((start, max(stop, start + 1)))
        x += w * scale + gaps[i + 1] * scale
    field = np.full(width, -1, np.int32)
    start = np.zeros(width, np.float32)
    span = np.ones(width, np.float32)
    for i, (a, b) in enumerate(edges):
        field[a:b], start[a:b], span[a:b] = i, a, b - a
    return field, start, span


def _hud_strip(cfg: RenderConfig, hud: HudValues):
    """(hud_rows, W) uint8 colour ids of the HUD strip for one car."""
    width = cfg.frame_size
    field, start, span = _hud_layout(width)
    col = np.arange(width, dtype=np.float32) + 0.5
    values = jnp.stack(
        [
            jnp.clip(hud.fuel, 0, 1),
            jnp.clip(hud.tire, 0, 1),
            jnp.clip(hud.speed, 0, 1),
            jnp.clip(hud.steer, -1, 1),
            hud.box.astype(jnp.float32),
            hud.backwards.astype(jnp.float32),
        ]
    )
    v = values[np.maximum(field, 0)]  # (W,)
    mid = start + 0.5 * span  # the steering bar fills from its centre towards the side it steers to
    steer_to = mid - v * 0.5 * span  # steering left (positive) fills to the left
    is_steer = field == HUD_FIELDS.index("steer")
    filled = jnp.where(is_steer, (col >= jnp.minimum(mid, steer_to) - 0.5) & (col <= jnp.maximum(mid, steer_to) + 0.5),
                       col < start + v * span)
    fill_ids = np.asarray(HUD_FILL, np.uint8)[np.maximum(field, 0)]
    if hud.compound is not None:
        tire_fill = jnp.asarray(TIRE_FILL, jnp.uint8)[jnp.clip(hud.compound, 0, len(TIRE_FILL) - 1)]
        fill_ids = jnp.where(field == HUD_FIELDS.index("tire"), tire_fill, fill_ids)
    row = jnp.where(filled, fill_ids, np.uint8(HUD_EMPTY))
    row = jnp.where(field >= 0, row, np.uint8(HUD_BACK))  # (W,)
    inner = np.zeros((cfg.hud_rows, 1), bool)
    inner[1:-1] = True  # one dark row above and below the bars
    strip = jnp.where(inner, row[None], np.uint8(HUD_BACK)).astype(jnp.uint8)
    if hud.safety_car is not None:  # the top row, dark in a green race, is the safety-car flag
        top = np.zeros((cfg.hud_rows, 1), bool)
        top[0] = True
        strip = jnp.where(top & hud.safety_car, np.uint8(SAFETY_CAR), strip)
    return strip


def _view(ids_flat, base, origin, pose, others, cfg: RenderConfig, texel: float):
    """One car's view (view_rows, W) colour ids: texture lookup, then other cars, then the own car."""
    forward, left = _camera_axes(cfg)
    x, y, yaw = pose
    cos, sin = jnp.cos(yaw), jnp.sin(yaw)
    size = cfg.texture_size
    # world = car + forward * (cos, sin) + left * (-sin, cos), in texel units; separable in rows and columns.
    u = ((x - origin[0]) / texel + forward * (cos / texel))[:, None] - (left * (sin / texel))[None, :]
    v = ((y - origin[1]) / texel + forward * (sin / texel))[:, None] + (left * (cos / texel))[None, :]
    iu = jnp.floor(u).astype(jnp.int32) & (size - 1)
    iv = jnp.floor(v).astype(jnp.int32) & (size - 1)
    ids = ids_flat.at[base + iv * size + iu].get(mode="promise_in_bounds")  # in range by construction

    # Other cars, painter's order. Their pose relative to this car's camera frame, then each pixel's
    # coordinates in the other car's body frame (again a row term plus a column term).
    ox, oy, oyaw = others
    dx, dy = ox - x, oy - y
    f_o = dx * cos + dy * sin
    l_o = -dx * sin + dy * cos
    rel = oyaw - yaw
    for j in range(ox.shape[0]):
        cr, sr = jnp.cos(rel[j]), jnp.sin(rel[j])
        df, dl = forward - f_o[j], left - l_o[j]
        along = (df * cr)[:, None] + (dl * sr)[None, :]
        across = (-df * sr)[:, None] + (dl * cr)[None, :]
        body = (jnp.abs(along) <= 0.5 * CAR_LENGTH) & (jnp.abs(across) <= 0.5 * CAR_WIDTH)
        nose = body & (along >= (0.5 - NOSE_FRACTION) * CAR_LENGTH)
        ids = jnp.where(body, jnp.where(nose, np.uint8(OTHER_NOSE), np.uint8(OTHER_CAR)), ids)

    body, nose = _own_car_sprite(cfg)
    own = np.where(nose, OWN_NOSE, OWN_CAR).astype(np.uint8)
    return jnp.where(body, own, ids)


def render_cars(texture: TrackTexture, xy, yaw, hud: HudValues, track_cfg: TrackConfig, cfg: RenderConfig,
                track_id=None):
    """Frames (C, H, W, 3) uint8, one per car of one environment.

    `texture` is either one track's map, or a pool of maps (leading axis) with `track_id` selecting one: the
    pool is indexed by a flat gather, so under vmap over environments the pool is never copied per env.
    """
    texel = texel_metres(track_cfg, cfg)
    size = cfg.texture_size
    ids_flat = texture.ids.reshape(-1)
    if track_id is None:
        base, origin = 0, texture.origin
    else:
        base, origin = track_id.astype(jnp.int32) * (size * size), texture.origin[track_id]
    num_cars = xy.shape[0]
    # For car i, the others are every j != i (a static table; empty for a single car).
    others_idx = np.array([[j for j in range(num_cars) if j != i] for i in range(num_cars)], np.int32)
    others_idx = others_idx.reshape(num_cars, num_cars - 1)

    def one(i, pose):
        o = jnp.asarray(others_idx)[i]
        view = _view(ids_flat, base, origin, pose, (xy[o, 0], xy[o, 1], yaw[o]), cfg, texel)
        if cfg.hud:
            view = jnp.concatenate([view, _hud_strip(cfg, jax.tree_util.tree_map(lambda a: a[i], hud))], axis=0)
        # One palette lookup makes the colours. int32 indices: with uint8 ones this gather runs at half speed,
        # and a gather is the cheapest way found to produce the (H, W, 3) layout on XLA's CPU backend.
        return jnp.asarray(PALETTE).at[view.astype(jnp.int32)].get(mode="promise_in_bounds")

    return jax.vmap(one)(jnp.arange(num_cars), (xy[:, 0], xy[:, 1], yaw))


def texture_rgb(texture: TrackTexture) -> jax.Array:
    """The whole map as colours (R, R, 3), row 0 at the lowest y (flip it to show north up)."""
    return jnp.asarray(PALETTE)[texture.ids.astype(jnp.int32)]
