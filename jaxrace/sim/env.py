"""The race environment: track, car, resources and race logic composed into a stateless, gymnax-style env.

    env = RaceEnv(EnvConfig(num_cars=1))
    params = env.default_params()
    obs, state = env.reset(key, params)
    obs, state, reward, done, info = env.step(key, state, action, params)

`EnvConfig` is static and hashable (shapes: cars, track resolution, frame size, resource mode); `EnvParams` is
a pytree of traced numbers, so changing a rate, the friction or the pit time never recompiles. Per-car arrays
have a leading axis of `num_cars`; an action is (num_cars, 4) = steer [-1, 1], throttle [0, 1], brake [0, 1],
box (>= 0.5 asks for a pit stop), or (num_cars, 6) with the stop's service after them: the compound to fit
(an index into resources.COMPOUNDS; < 0 the same again) and the tank level to fill to ([0, 1]); a 4-column
action asks for the same compound and a full tank. The service is fixed when the stop is asked for.
`done` is for the whole environment: every car is out (finished, crashed, stalled) or the time limit is
reached; `info` keeps terminated and truncated apart.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxrace.sim import contact, render, resources
from jaxrace.sim import track as tracks
from jaxrace.sim.car import CarParams, CarState, init_car, step_car
from jaxrace.sim.race import RaceParams, RaceState, advance, draw_safety_car, init_race, positions, safety_car_out
from jaxrace.sim.resources import ResourceParams, Resources
from jaxrace.sim.track import Track, TrackConfig

ACTION_SIZE = 4
ACTION_NAMES = ("steer", "throttle", "brake", "box")
SERVICE_ACTION_SIZE = 6  # + the stop's compound and fuel level
SERVICE_ACTION_NAMES = ACTION_NAMES + ("compound", "fuel_to")
SPEED_SCALE = 50.0  # m/s, normalises the speed feature
CURVATURE_SCALE = 20.0  # m, normalises curvature features (1/m)


@dataclass(frozen=True)
class EnvConfig:
    """Static settings: everything that fixes an array shape or a branch of the computation."""

    num_cars: int = 1
    track: TrackConfig = field(default_factory=TrackConfig)
    resource_mode: str = "physical"  # or "paper"
    lookahead: tuple = (5.0, 10.0, 20.0, 30.0, 45.0, 60.0, 80.0, 100.0)  # m, curvature probes ahead
    car_radius: float = 1.4  # m, contact disc
    # Camera frames in the observation (see jaxrace.sim.render). 0 = features only; 64 = the driver's view.
    frame_size: int = 0
    view_metres: float = 48.0  # width of the view (zoom)
    hud: bool = True  # HUD strip: fuel, tire, speed, steering, box requested, driving backwards
    texture_size: int = 1024  # texels per side of each track's pre-rasterised map
    car_row: float = render.CAR_ROW_FRACTION  # how far down the view the car sits (lower sees further ahead)
    # The car's steering ratio (CarParams.steer_grip, set by default_params): 0 = fixed (full lock = max_steer
    # at any speed); > 0 = speed-sensitive, full lock asks this multiple of the road grip. A driver export records
    # the value it trained with, and every face races it with the same.
    steer_grip: float = 0.0

    def __post_init__(self):
        if not isinstance(self.num_cars, int) or self.num_cars < 1:
            raise ValueError(f"EnvConfig.num_cars must be an integer >= 1, got {self.num_cars!r}")
        if self.resource_mode not in resources.MODES:
            raise ValueError(f"EnvConfig.resource_mode must be one of {resources.MODES}, got {self.resource_mode!r}")
        if not self.car_radius > 0:
            raise ValueError(f"EnvConfig.car_radius must be > 0, got {self.car_radius}")
        object.__setattr__(self, "lookahead", tuple(float(d) for d in self.lookahead))
        if not isinstance(self.frame_size, int) or self.frame_size < 0:
            raise ValueError(f"EnvConfig.frame_size must be an integer >= 0 (0 = no frames), got {self.frame_size!r}")
        if self.frame_size:
            _ = self.render_config  # validates the rendering fields
        if not self.steer_grip >= 0:
            raise ValueError(f"EnvConfig.steer_grip must be >= 0 (0 = fixed steering ratio), got {self.steer_grip}")

    @property
    def render_config(self) -> render.RenderConfig:
        return render.RenderConfig(self.frame_size, self.view_metres, self.hud, self.texture_size, self.car_row)


@struct.dataclass
class EnvParams:
    car: CarParams = CarParams()
    resources: ResourceParams = ResourceParams()
    race: RaceParams = RaceParams()
    tracks: Track | None = None  # optional pool (leading axis) to draw from at reset, instead of generating
    # Pre-rasterised maps aligned with `tracks` (when frames are on): frames gather from them by track_id, so
    # no per-env copy of a map is ever made or carried in the state.
    textures: render.TrackTexture | None = None


@struct.dataclass
class EnvState:
    track: Track
    track_id: jax.Array  # () index into the pool (0 when generated)
    car: CarState
    res: Resources
    race: RaceState
    step: jax.Array  # () int
    # The track's map when frames are on and it is not in a pool (generated tracks, reset_on_track).
    texture: render.TrackTexture | None = None


@struct.dataclass
class Observation:
    features: jax.Array  # (C, F) float32, track-relative (see feature_names)
    frame: jax.Array | None = None  # (C, H, W, 3) uint8, when the renderer is on


# ---------------------------------------------------------------------------------------------------------
# Validation of traced parameters (on concrete values, before anything is traced)

_POSITIVE = {
    "car": ("wheelbase", "max_steer", "mass", "max_power", "max_drive_force", "max_brake_force", "mu", "top_speed"),
    "resources": ("cliff_width",),
    "race": ("dt", "pit_speed", "sc_delta_speed"),
}
_NON_NEGATIVE = {
    "car": ("drag", "rolling", "grass_grip", "grass_rolling", "steer_grip"),
    "resources": (
        "fuel_mass", "load_sensitivity", "fuel_per_mj", "idle_burn", "wear_per_mj", "slide_wear", "grip_fade",
        "cliff_drop",
        "paper_fuel_rate_lo", "paper_fuel_rate_hi", "paper_tire_rate_lo", "paper_tire_rate_hi",
    ),
    "race": (
        "pit_time", "refuel_time", "tyre_change_time", "decision_distance", "off_track_limit", "stall_speed",
        "grid_spacing", "progress_reward", "time_cost", "off_track_cost", "crash_cost", "slide_cost", "delta_cost",
        "lap_sized_m",
    ),
}


def _concrete(x):
    return not isinstance(x, jax.core.Tracer)


def validate_params(params: EnvParams) -> EnvParams:
    """Raise ValueError naming the first invalid field. Traced values are skipped (they were checked earlier)."""

    def value(group, name):
        v = getattr(getattr(params, group), name)
        if not _concrete(v):
            return None
        arr = np.asarray(v)
        if not bool(np.all(np.isfinite(arr))):
            raise ValueError(f"EnvParams.{group}.{name} must be finite, got {v!r}")
        return arr

    for group, names in _POSITIVE.items():
        for name in names:
            v = value(group, name)
            if v is not None and not bool(np.all(v > 0)):
                raise ValueError(f"EnvParams.{group}.{name} must be > 0, got {v!r}")
    for group, names in _NON_NEGATIVE.items():
        for name in names:
            v = value(group, name)
            if v is not None and not bool(np.all(v >= 0)):
                raise ValueError(f"EnvParams.{group}.{name} must be >= 0, got {v!r}")
    for name in ("num_laps", "max_steps"):
        v = value("race", name)
        if v is not None and not bool(np.all(v >= 1)):
            raise ValueError(f"EnvParams.race.{name} must be >= 1, got {v!r}")
    for lo, hi in (("paper_fuel_rate_lo", "paper_fuel_rate_hi"), ("paper_tire_rate_lo", "paper_tire_rate_hi")):
        a, b = value("resources", lo), value("resources", hi)
        if a is not None and b is not None and not bool(np.all(a <= b)):
            raise ValueError(f"EnvParams.resources.{lo} must be <= {hi}")
    v = value("resources", "cliff_at")
    if v is not None and not bool(np.all((v >= 0) & (v <= 1))):
        raise ValueError(f"EnvParams.resources.cliff_at must be in [0, 1], got {v!r}")
    v = value("resources", "compound_grip")
    if v is not None and not bool(np.all(v > 0)):
        raise ValueError(f"EnvParams.resources.compound_grip must be > 0, got {v!r}")
    v = value("resources", "compound_wear")
    if v is not None and not bool(np.all(v >= 0)):
        raise ValueError(f"EnvParams.resources.compound_wear must be >= 0, got {v!r}")
    v, at = value("resources", "compound_cliff_shift"), value("resources", "cliff_at")
    if v is not None and at is not None and not bool(np.all((at + v >= 0) & (at + v <= 1))):
        raise ValueError(f"EnvParams.resources.cliff_at + compound_cliff_shift must be in [0, 1], got {at + v!r}")
    v = value("race", "sc_rate")
    if v is not None and not bool(np.all((v >= 0) & (v <= 1))):
        raise ValueError(f"EnvParams.race.sc_rate must be a probability in [0, 1], got {v!r}")
    v = value("race", "sc_stop_share")
    if v is not None and not bool(np.all((v >= 0) & (v <= 1))):
        raise ValueError(f"EnvParams.race.sc_stop_share must be in [0, 1], got {v!r}")
    lo, hi = value("race", "sc_min_laps"), value("race", "sc_max_laps")
    if lo is not None and hi is not None and not bool(np.all((lo >= 1) & (hi >= lo))):
        raise ValueError(f"EnvParams.race.sc_min_laps must be >= 1 and sc_max_laps >= it, got {lo!r}, {hi!r}")
    v = value("resources", "start_fuel")
    if v is not None and not bool(np.all((v > 0) & (v <= 1))):
        raise ValueError(f"EnvParams.resources.start_fuel must be in (0, 1], got {v!r}")
    v = value("resources", "start_compound")
    if v is not None and not bool(np.all((v >= 0) & (v < len(resources.COMPOUNDS)))):
        raise ValueError(f"EnvParams.resources.start_compound must index {resources.COMPOUNDS}, got {v!r}")
    v = value("car", "grass_grip")
    if v is not None and not bool(np.all(v <= 1)):
        raise ValueError(f"EnvParams.car.grass_grip must be <= 1, got {v!r}")
    return params


def _all_concrete(tree) -> bool:
    return all(_concrete(leaf) for leaf in jax.tree_util.tree_leaves(tree))


# ---------------------------------------------------------------------------------------------------------


class RaceEnv:
    """Stateless race environment; all methods are pure and jit/vmap friendly."""

    def __init__(self, config: EnvConfig = EnvConfig()):
        self.config = config

    # -- parameters ------------------------------------------------------------------------------------
    def default_params(self, **race_overrides) -> EnvParams:
        params = EnvParams(race=dataclasses.replace(RaceParams(), **race_overrides),
                           car=CarParams(steer_grip=self.config.steer_grip))
        return validate_params(params)

    def with_track_pool(self, params: EnvParams, key, size: int) -> EnvParams:
        """Params whose resets draw from `size` pre-generated tracks (cheap resets inside training)."""
        pool = jax.jit(tracks.generate_pool, static_argnums=(1, 2))(key, size, self.config.track)
        textures = None
        if self.config.frame_size:
            build = jax.jit(render.build_textures, static_argnums=(1, 2))
            textures = build(pool, self.config.track, self.config.render_config)
        return params.replace(tracks=pool, textures=textures)

    # -- spaces ----------------------------------------------------------------------------------------
    @property
    def num_cars(self) -> int:
        return self.config.num_cars

    def feature_names(self) -> tuple:
        look = tuple(f"curvature_{d:g}m" for d in self.config.lookahead)
        return (
            "speed", "lateral", "heading_sin", "heading_cos", *look, "fuel", "tire", "grip", "on_grass",
            "in_pit_section", "box_pending", "in_pit_lane", "to_pit_box", "lap_fraction", "laps_left", "steer",
            "safety_car",
        )

    @property
    def num_features(self) -> int:
        return len(self.feature_names())

    # -- reset -----------------------------------------------------------------------------------------
    def reset(self, key, params: EnvParams):
        if _all_concrete(params):
            validate_params(params)
        k_track, k_res = jax.random.split(key)
        if params.tracks is None:
            track = tracks.generate(k_track, self.config.track)
            track_id = jnp.zeros((), jnp.int32)
        else:
            pool_size = params.tracks.length.shape[0]
            track_id = jax.random.randint(k_track, (), 0, pool_size)
            track = jax.tree_util.tree_map(lambda x: x[track_id], params.tracks)
        return self.reset_on_track(k_res, track, params, track_id)

    def reset_on_track(self, key, track: Track, params: EnvParams, track_id=None):
        """Start a race on a given track: the grid behind the line, full tanks, fresh tires.

        With frames on, a `track_id` means the track is that entry of the pool, whose map is in
        `params.textures`; without one (or without pool maps) the track's map is rasterised here into the state.
        """
        n = self.config.num_cars
        slot = jnp.arange(n, dtype=jnp.float32)
        behind = slot * params.race.grid_spacing
        xy_line, heading, _ = tracks.point_at(track, -behind)
        side = jnp.where(jnp.arange(n) % 2 == 0, 1.0, -1.0) * (track.half_width[0] / 3.0) * (n > 1)
        normal = jnp.stack([-jnp.sin(heading), jnp.cos(heading)], axis=-1)
        xy = xy_line + side[:, None] * normal
        car = init_car(xy[:, 0], xy[:, 1], heading)
        s, lateral, index, seg_heading = jax.vmap(tracks.project, (None, 0))(track, xy)
        # the safety car's own key, folded off: the resources draw from `key` exactly as before it existed
        sc = draw_safety_car(jax.random.fold_in(key, 0x5AFE), params.race)
        race = init_race(-behind, s, lateral, _wrap(heading - seg_heading), index, sc)
        texture = None
        if self.config.frame_size and (track_id is None or params.textures is None):
            texture = render.build_texture(track, self.config.track, self.config.render_config)
        state = EnvState(
            track=track,
            track_id=jnp.zeros((), jnp.int32) if track_id is None else track_id,
            car=car,
            res=resources.init_resources(key, n, params.resources, params.resources.start_compound,
                                         params.resources.start_fuel),
            race=race,
            step=jnp.zeros((), jnp.int32),
            texture=texture,
        )
        return self.observe(state, params), state

    # -- step ------------------------------------------------------------------------------------------
    def _check_action(self, action):
        action = jnp.asarray(action)
        n = self.config.num_cars
        if action.ndim == 1 and n == 1:
            action = action[None]
        if action.shape not in ((n, ACTION_SIZE), (n, SERVICE_ACTION_SIZE)):
            raise ValueError(
                f"action must have shape ({n}, {ACTION_SIZE}) = (num_cars, [steer, throttle, brake, box]) or "
                f"({n}, {SERVICE_ACTION_SIZE}) with [compound, fuel_to] after them, got {tuple(action.shape)}"
            )
        if not jnp.issubdtype(action.dtype, jnp.floating):
            action = action.astype(jnp.float32)
        return action

    def step(self, key, state: EnvState, action, params: EnvParams):
        action = self._check_action(action)
        cfg, track, race = self.config, state.track, state.race
        finite = jnp.isfinite(action)
        invalid_action = ~jnp.all(finite, axis=-1)
        action = jnp.where(finite, action, 0.0)
        steer = jnp.clip(action[:, 0], -1.0, 1.0)
        throttle = jnp.clip(action[:, 1], 0.0, 1.0)
        brake = jnp.clip(action[:, 2], 0.0, 1.0)
        box_request = action[:, 3] >= 0.5
        if action.shape[1] == SERVICE_ACTION_SIZE:  # the service a stop asked for now will give
            asked = box_request & ~race.box_pending
            compound = jnp.clip(jnp.round(action[:, 4]), -1, len(resources.COMPOUNDS) - 1).astype(jnp.int32)
            race = race.replace(box_compound=jnp.where(asked, compound, race.box_compound),
                                box_fuel=jnp.where(asked, jnp.clip(action[:, 5], 0.0, 1.0), race.box_fuel))

        active = ~(race.finished | race.crashed | race.stalled)
        on_grass = jnp.abs(race.lateral) > track.half_width[race.index]
        surface = jnp.where(on_grass, params.car.grass_grip, track.friction[race.index])
        tyre_grip, mass, drive_enabled = resources.car_effects(
            state.res, cfg.resource_mode, params.car.mass, params.resources
        )
        car, tele = step_car(
            state.car,
            steer,
            throttle,
            brake,
            grip=params.car.mu * tyre_grip * surface,
            mass=mass,
            drive_enabled=drive_enabled,
            on_grass=on_grass,
            params=params.car,
            dt=params.race.dt,
        )
        # Cars that are out stay where they are (and become ghosts for contact).
        frozen = state.car.replace(speed=jnp.zeros_like(state.car.speed), slide=jnp.zeros_like(state.car.slide))
        car = _tree_where(active, car, frozen)
        car = car.replace(speed=jnp.where(race.in_pit_lane, jnp.minimum(car.speed, params.race.pit_speed), car.speed))

        xy = jnp.stack([car.x, car.y], axis=-1)
        xy, touched = contact.separate_cars(xy, active, cfg.car_radius)
        xy, hit = contact.push_out_of_obstacles(xy, track.obstacles, cfg.car_radius)
        hit = hit & active
        speed = car.speed * jnp.where(touched, 0.97, 1.0) * jnp.where(hit, 0.5, 1.0)
        car = car.replace(x=xy[:, 0], y=xy[:, 1], speed=speed)

        s, lateral, index, seg_heading = jax.vmap(tracks.project, (None, 0, 0))(track, xy, race.index)
        sized = params.race.lap_sized_m
        use_scale = jnp.where(sized > 0, sized / track.length, 1.0)
        res = resources.deplete(state.res, cfg.resource_mode, tele.drive_power, tele.tyre_power, car.slide,
                                params.race.dt, params.resources, scale=use_scale)
        res = _tree_where(active, res, state.res)
        fuel_empty = (res.fuel <= 0.0) if cfg.resource_mode == "physical" else jnp.zeros_like(active)
        fuel_to = race.box_fuel if cfg.resource_mode == "physical" else jnp.ones_like(race.box_fuel)
        compound = jnp.where(race.box_compound >= 0, race.box_compound, res.compound)
        service_time = (params.race.refuel_time * jnp.maximum(fuel_to - res.fuel, 0.0)
                        + params.race.tyre_change_time)
        race, ev = advance(
            race,
            track,
            s_new=s,
            lateral=lateral,
            heading_error=_wrap(car.yaw - seg_heading),
            index=index,
            speed_before=state.car.speed,
            speed_after=car.speed,
            box_request=box_request,
            active=active,
            fuel_empty=fuel_empty,
            params=params.race,
            service_time=service_time,
        )
        res = resources.refill(res, ev["pit_served"], compound, fuel_to)
        race = race.replace(box_compound=jnp.where(ev["pit_served"], -1, race.box_compound),
                            box_fuel=jnp.where(ev["pit_served"], 1.0, race.box_fuel))
        car = car.replace(speed=jnp.where(ev["pit_served"], jnp.minimum(car.speed, params.race.pit_speed), car.speed))

        rp = params.race
        off_track = (jnp.abs(lateral) > track.half_width[index]) & active
        reward = (
            rp.progress_reward * ev["progress_delta"]
            - rp.time_cost * ev["clock_delta"]
            - rp.off_track_cost * rp.dt * off_track
            - rp.crash_cost * ev["crashed_now"]
            - rp.slide_cost * rp.dt * car.slide * active
            - rp.delta_cost * rp.dt * ev["delta_excess"]
        )
        out = race.finished | race.crashed | race.stalled
        terminated = jnp.all(out)
        step = state.step + 1
        truncated = (step >= rp.max_steps) & ~terminated
        new_state = state.replace(car=car, res=res, race=race, step=step)
        info = {
            "lap": race.laps_done,
            "lap_time": race.last_lap_time,
            "lap_completed": ev["lap_completed"],
            "race_time": race.race_time,
            "fuel": res.fuel,
            "tire": res.tire,
            "compound": res.compound,
            "pit_stops": race.pit_stops,
            "stop_time": ev["pit_added"],
            "safety_car": safety_car_out(race),
            "sc_violation_s": race.sc_violation_s,
            "pit_served": ev["pit_served"],
            "box_pending": race.box_pending,
            "decision_point": ev["decision_point"],
            "off_track": off_track,
            "shortcut": ev["shortcut"],
            "speed": car.speed,
            "progress": race.progress,
            "position": positions(race),
            "finished": race.finished,
            "crashed": race.crashed,
            "stalled": race.stalled,
            "car_terminated": out,
            "terminated": terminated,
            "truncated": truncated,
            "invalid_action": invalid_action,
            "contact": touched | hit,
        }
        return self.observe(new_state, params), new_state, reward, terminated | truncated, info

    # -- observation -----------------------------------------------------------------------------------
    def observe(self, state: EnvState, params: EnvParams) -> Observation:
        track, race, res, car = state.track, state.race, state.res, state.car
        half_width = track.half_width[race.index]
        look = jnp.asarray(self.config.lookahead)
        curv = tracks.curvature_at(track, race.s[:, None] + look[None, :]) * CURVATURE_SCALE
        if self.config.resource_mode == "physical":
            grip = resources.grip_factor(res.tire, params.resources, res.compound)
        else:
            grip = jnp.ones_like(res.tire)
        num_laps = jnp.asarray(params.race.num_laps, jnp.float32)
        features = jnp.concatenate(
            [
                jnp.stack([car.speed / SPEED_SCALE, race.lateral / half_width, jnp.sin(race.heading_error),
                           jnp.cos(race.heading_error)], axis=-1),
                curv,
                jnp.stack(
                    [
                        res.fuel,
                        res.tire,
                        grip,
                        (jnp.abs(race.lateral) > half_width).astype(jnp.float32),
                        ((race.s >= track.pit_start) & (race.s <= track.pit_end)).astype(jnp.float32),
                        race.box_pending.astype(jnp.float32),
                        race.in_pit_lane.astype(jnp.float32),
                        jnp.mod(track.pit_box - race.s, track.length) / track.length,
                        jnp.mod(race.progress, track.length) / track.length,
                        (num_laps - race.laps_done) / num_laps,
                        car.steer / jnp.maximum(params.car.max_steer, 1e-6),
                        safety_car_out(race).astype(jnp.float32),
                    ],
                    axis=-1,
                ),
            ],
            axis=-1,
        ).astype(jnp.float32)
        frame = self.render(state, params) if self.config.frame_size else None
        return Observation(features=features, frame=frame)

    def render(self, state: EnvState, params: EnvParams, config: render.RenderConfig | None = None):
        """(C, H, W, 3) uint8 camera frames, one per car. `config` may change the view (e.g. a larger one
        for GIFs) but must keep the env's texture_size, since it samples the same maps."""
        cfg = self.config.render_config if config is None else config
        if cfg.texture_size != self.config.texture_size:
            raise ValueError(f"render config texture_size {cfg.texture_size} != the env's {self.config.texture_size}")
        car, race, res = state.car, state.race, state.res
        hud = render.HudValues(
            fuel=res.fuel,
            tire=res.tire,
            speed=car.speed / SPEED_SCALE,
            steer=car.steer / jnp.maximum(params.car.max_steer, 1e-6),
            box=race.box_pending,
            backwards=jnp.cos(race.heading_error) < 0.0,
            compound=res.compound,
            safety_car=safety_car_out(race),
        )
        xy = jnp.stack([car.x, car.y], axis=-1)
        if state.texture is not None:
            return render.render_cars(state.texture, xy, car.yaw, hud, self.config.track, cfg)
        if params.textures is None:
            raise ValueError("frames need a track map: use RaceEnv.with_track_pool or reset without a pool")
        return render.render_cars(params.textures, xy, car.yaw, hud, self.config.track, cfg, track_id=state.track_id)


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _tree_where(mask, a, b):
    """Per-car select between two pytrees whose leaves have a leading car axis."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)
