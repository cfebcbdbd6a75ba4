"""`make(env_id, **overrides) -> (env, env_params)`: the registered envs, gymnax 1.x's contract.

    env, env_params = jaxrace.make("Race-v0")
    obs, state = env.reset(key, env_params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, env_params)

Every id takes its settings by name as keyword overrides: for the car ids every field of `EnvConfig`,
`TrackConfig`, `CarParams`, `ResourceParams` and `RaceParams`, plus `action_repeat`, `pool_size` (tracks in the
pool resets draw from; 0 = a new track generated at every reset), `pool_seed`, and `tracks` (a Track, or a pool
of them with a leading axis, to race instead: e.g. held-out tracks); for `Stint-v0` the fields of
`StintConfig` and `StintParams`; for `Strategy-v0` those of `StrategyConfig` and `table` (a LapTable,
"expert" or "synthetic"). A name that is not a setting, or a value out of range, raises ConfigError naming it.
Where gymnax is installed the ids are registered with it too, as "jaxrace/<id>".
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxrace.errors import ConfigError
from jaxrace.sim import render, stints, strategy
from jaxrace.sim.car import CarParams
from jaxrace.sim.env import EnvConfig, EnvParams, RaceEnv, validate_params
from jaxrace.sim.lap_env import LapEnv
from jaxrace.sim.race import RaceParams
from jaxrace.sim.resources import ResourceParams
from jaxrace.sim.single_car import CarEnv
from jaxrace.sim.track import Track, TrackConfig

GYMNAX_PREFIX = "jaxrace/"
POOL_SIZE = 64  # tracks in a car env's pool by default
CAR_DEFAULTS = {"action_repeat": 4, "num_laps": 3, "pool_size": POOL_SIZE, "pool_seed": 0}


def _names(cls) -> tuple:
    return tuple(f.name for f in dataclasses.fields(cls))


def _split(env_id: str, overrides: dict, groups: dict) -> dict:
    """{group: {name: value}} of the overrides, each name in the first group that has it; unknown names raise."""
    out = {group: {} for group in groups}
    for name, value in overrides.items():
        group = next((g for g, names in groups.items() if name in names), None)
        if group is None:
            known = sorted({n for names in groups.values() for n in names})
            close = difflib.get_close_matches(name, known, n=3)
            hint = f"did you mean {', '.join(close)}?" if close else f"its settings: {', '.join(known)}"
            raise ConfigError(f"{env_id} has no setting {name!r}; {hint}")
        out[group][name] = value
    return out


def _checked(env_id: str, build: Callable):
    """build() with a ValueError or TypeError from a bad value turned into a ConfigError naming the env."""
    try:
        return build()
    except ConfigError:
        raise
    except (ValueError, TypeError) as err:
        raise ConfigError(f"{env_id}: {err}") from None


def _int_setting(env_id: str, name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{env_id}: {name} must be an integer >= {low}, got {value!r}")
    return value


# ----------------------------------------------------------------------------------------------- car envs
CAR_GROUPS = {
    "env": ("action_repeat", "pool_size", "pool_seed", "tracks"),
    "config": tuple(n for n in _names(EnvConfig) if n != "num_cars"),
    "track": _names(TrackConfig),
    "car": tuple(n for n in _names(CarParams) if n != "steer_grip"),  # EnvConfig.steer_grip sets it
    "resources": _names(ResourceParams),
    "race": _names(RaceParams),
}


def _car_env(env_id: str, observation: str, defaults: dict, **overrides):
    settings = _split(env_id, {**CAR_DEFAULTS, **defaults, **overrides}, CAR_GROUPS)
    env_settings, config_fields = settings["env"], settings["config"]
    repeat = _int_setting(env_id, "action_repeat", env_settings["action_repeat"], 1)
    pool_size = _int_setting(env_id, "pool_size", env_settings["pool_size"], 0)
    pool_seed = _int_setting(env_id, "pool_seed", env_settings["pool_seed"], 0)
    if settings["track"]:
        base = config_fields.get("track", TrackConfig())
        config_fields["track"] = _checked(env_id, lambda: dataclasses.replace(base, **settings["track"]))
    config = _checked(env_id, lambda: EnvConfig(num_cars=1, **config_fields))
    race_env = RaceEnv(config)
    base = race_env.default_params()

    def params_of():
        return validate_params(EnvParams(car=dataclasses.replace(base.car, **settings["car"]),
                                         resources=dataclasses.replace(base.resources, **settings["resources"]),
                                         race=dataclasses.replace(base.race, **settings["race"])))

    params = _checked(env_id, params_of)
    if env_settings.get("tracks") is not None:
        params = _checked(env_id, lambda: _own_pool(race_env, params, env_settings["tracks"]))
    elif pool_size:
        tracks, textures = _pool(config, pool_seed, pool_size)
        params = params.replace(tracks=tracks, textures=textures)
    env = _checked(env_id, lambda: CarEnv(config, params, observation, repeat, name=env_id))
    return env, params


@functools.lru_cache(maxsize=4)
def _pool(config: EnvConfig, seed: int, size: int):
    """(tracks, textures) of a pool: kept for the next make of the same kind (building one takes seconds)."""
    params = RaceEnv(config).with_track_pool(EnvParams(), jax.random.PRNGKey(seed), size)
    return params.tracks, params.textures


def _own_pool(race_env: RaceEnv, params: EnvParams, tracks: Track) -> EnvParams:
    """Params whose resets draw from the given tracks (a Track with a leading axis, or one track)."""
    if not isinstance(tracks, Track):
        raise ConfigError(f"tracks must be a Track (one, or a pool with a leading axis), got {type(tracks).__name__}")
    if jnp.ndim(tracks.length) == 0:
        tracks = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], tracks)
    textures = None
    if race_env.config.frame_size:
        textures = jax.jit(render.build_textures, static_argnums=(1, 2))(tracks, race_env.config.track,
                                                                          race_env.config.render_config)
    return params.replace(tracks=tracks, textures=textures)


# ----------------------------------------------------------------------------------------------- lap envs
def _stint_env(env_id: str, **overrides):
    settings = _split(env_id, overrides, {"config": _names(stints.StintConfig), "params": _names(stints.StintParams)})
    config = _checked(env_id, lambda: stints.StintConfig(**settings["config"]))
    params = _checked(env_id, lambda: stints.default_params(**settings["params"]))
    return LapEnv(stints.StintEnv(config), params, config.num_actions, name=env_id), params


def _strategy_env(env_id: str, table="expert", **overrides):
    settings = _split(env_id, overrides, {"config": _names(strategy.StrategyConfig)})
    config = _checked(env_id, lambda: strategy.StrategyConfig(**settings["config"]))
    if isinstance(table, str):
        named = {"expert": strategy.default_lap_table, "synthetic": strategy.synthetic_lap_table}
        if table not in named:
            raise ConfigError(f"{env_id}: table must be a LapTable, 'expert' or 'synthetic', got {table!r}")
        table = named[table]()
    elif not isinstance(table, strategy.LapTable):
        raise ConfigError(f"{env_id}: table must be a LapTable, 'expert' or 'synthetic', got {type(table).__name__}")
    _checked(env_id, lambda: strategy.validate_lap_table(table))
    race = strategy.StrategyEnv(config)
    params = race.default_params(table)
    return LapEnv(race, params, 2, name=env_id), params


# ----------------------------------------------------------------------------------------------- registry
_REGISTRY: dict[str, Callable] = {
    "Race-v0": functools.partial(_car_env, "Race-v0", "frame", {"frame_size": 64}),
    "RaceFeatures-v0": functools.partial(_car_env, "RaceFeatures-v0", "features", {"frame_size": 0}),
    "Stint-v0": functools.partial(_stint_env, "Stint-v0"),
    "Strategy-v0": functools.partial(_strategy_env, "Strategy-v0"),
}


def registered_envs() -> list:
    """The ids `make` builds."""
    return list(_REGISTRY)


def register(env_id: str, factory: Callable) -> None:
    """Add an id: factory(**overrides) -> (env, env_params)."""
    if not isinstance(env_id, str) or not env_id:
        raise ConfigError(f"an env id must be a non-empty string, got {env_id!r}")
    if env_id in _REGISTRY:
        raise ConfigError(f"{env_id} is already registered")
    _REGISTRY[env_id] = factory
    _register_one_with_gymnax(env_id)


def make(env_id: str, **overrides):
    """(env, env_params) of a registered id, its settings overridden by name (see the module doc)."""
    if env_id.startswith(GYMNAX_PREFIX):
        env_id = env_id[len(GYMNAX_PREFIX):]
    if env_id not in _REGISTRY:
        close = difflib.get_close_matches(env_id, list(_REGISTRY), n=1)
        hint = f"; did you mean {close[0]}?" if close else ""
        raise ConfigError(f"no env {env_id!r}{hint} (registered: {', '.join(_REGISTRY)})")
    return _REGISTRY[env_id](**overrides)


# ----------------------------------------------------------------------------------------------- gymnax
def _env_only(env_id: str, **overrides):
    return make(env_id, **overrides)[0]


def _register_one_with_gymnax(env_id: str) -> None:
    import sys

    gymnax = sys.modules.get("gymnax")
    if gymnax is None or not hasattr(gymnax, "register"):
        return
    if GYMNAX_PREFIX + env_id not in gymnax.registered_envs:
        gymnax.register(GYMNAX_PREFIX + env_id, functools.partial(_env_only, env_id))


def register_with_gymnax() -> None:
    """Register every id with an imported gymnax as "jaxrace/<id>" (jaxrace's import arranges this)."""
    for env_id in _REGISTRY:
        _register_one_with_gymnax(env_id)
