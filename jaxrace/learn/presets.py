"""Named configurations of the trainers: the driver's, the strategist's and the joint one."""

from __future__ import annotations

import dataclasses
import importlib.resources
import tomllib

from jaxrace.errors import ConfigError
from jaxrace.learn import joint, overrides, ppo
from jaxrace.learn.driver import DriverConfig
from jaxrace.learn.pit import PAPER_PPO, PitTrainConfig
from jaxrace.sim.stints import StintConfig
from jaxrace.sim.strategy import StrategyConfig

DRIVER_PRESETS = ("default", "racing", "long", "small", "tiny")
JOINT_PRESETS = ("default", "tiny")
VALIDATION_SEEDS = range(2000, 2010)  # model selection only: never the held-out seeds a report races
CENSUS_SEEDS = range(2000, 2200)  # the selection's crash census (3-lap races), beside the validation races
PIT_PRESETS = ("fast", "paper")


def _preset_fields(layer: str, name: str) -> dict:
    """The fields a preset file (jaxrace/data/presets/LAYER/NAME.toml) sets over its base."""
    path = importlib.resources.files("jaxrace.data").joinpath("presets", layer, f"{name}.toml")
    return tomllib.loads(path.read_text())


def driver_preset(name: str) -> DriverConfig:
    """The driver preset `name`, read from its file (jaxrace/data/presets/driver/; `jaxrace config show NAME`
    prints it resolved): default, the centreline driver; racing, taught on the min-curvature line; long, racing
    trained longer; small, a few minutes; tiny, seconds. A file's `base` names the preset it starts from."""
    if name not in DRIVER_PRESETS:
        raise ConfigError(f"preset must be one of {DRIVER_PRESETS}, got {name!r}")
    fields = _preset_fields("driver", name)
    base = fields.pop("base", None)
    return overrides.from_mapping(driver_preset(base) if base else DriverConfig(), fields)


# Track lengths of the procedural generator span ~0.5x to ~1.6x their mean; fuel, wear and lap time follow.
TRACK_LENGTH_SCALE = (0.5, 1.7)
# A lap on a real track can burn more than the table predicts, most on a near-empty tank (experiments/
# fuel_misfit.py measures it on validation tracks): the plan keeps this much of a lap's fuel spare.
FUEL_MARGIN = 0.2
# Beside its length, a track's own fuel per lap, wear and lap time spread around the table's (validation tracks,
# experiments/results/strategist_margin/): each training race draws its factors within +- this share.
RATE_SPREAD = 0.15
# Worn sets crash in races where the table's laps on them all finished (a cell holds a handful of tracks): no lap
# starts below a quarter of the tread, the table's last grid level before the cliff.
TIRE_FLOOR = 0.25


def pit_preset(name: str = "fast", reward_mode: str = "race_time", race_laps: int = 10) -> PitTrainConfig:
    env = StrategyConfig(race_laps=race_laps, reward_mode=reward_mode)
    if name == "fast":
        if reward_mode == "race_time":  # trained across tracks (length and rates), reading its lap's fuel and wear
            env = dataclasses.replace(env, length_scale=TRACK_LENGTH_SCALE, rate_spread=RATE_SPREAD,
                                      observe_rates=True, fuel_margin=FUEL_MARGIN, tire_floor=TIRE_FLOOR)
        # 300 updates: the spread of tracks needs more than 60 to bring every seed to the DP optimum
        # (experiments/results/strategist_margin/)
        config = PitTrainConfig(env=env, num_updates=300 if reward_mode == "race_time" else 30)
        if reward_mode != "race_time":  # Eq. 5 rewards are O(100): the paper's discount keeps returns bounded
            config = dataclasses.replace(config, ppo=dataclasses.replace(config.ppo, gamma=0.99))
        return config
    if name == "paper":
        return PitTrainConfig(
            num_envs=1, num_steps=2048, num_updates=500_000 // 2048, hidden=(64, 64), ppo=PAPER_PPO, env=env,
            advantage_norm="minibatch",
        )
    raise ConfigError(f"unknown preset {name!r}; choose from {PIT_PRESETS}")


def stint_pit_preset(stint: StintConfig | None = None) -> PitTrainConfig:
    """The strategist on the stint race (sim.stints: compounds, fuel load, safety cars): each rollout is one
    whole race per env (the grid decision and every lap). Sixteen actions, where a good plan differs from a
    worse one by a few seconds of ~900 behind random safety cars: two epochs of many small minibatches and more
    entropy than the lap-table preset, on a small network; ~50 s of training for 8 seeds on 2 cores with
    --devices 2 (the settings measured against each other: experiments/results/stint_strategist.txt)."""
    stint = StintConfig() if stint is None else stint
    return PitTrainConfig(num_envs=1024, num_steps=stint.race_laps + 1, num_updates=160, hidden=(32, 32), stint=stint,
                          ppo=ppo.PPOConfig(learning_rate=3e-3, gamma=1.0, gae_lambda=0.95, ent_coef=0.03,
                                            num_epochs=2, num_minibatches=64))


def joint_preset(name: str) -> joint.JointConfig:
    """The joint preset `name` (jaxrace/data/presets/joint/): default, or tiny (seconds: the tests')."""
    if name not in JOINT_PRESETS:
        raise ConfigError(f"joint preset must be one of {JOINT_PRESETS}, got {name!r}")
    return overrides.from_mapping(joint.JointConfig(), _preset_fields("joint", name))


def joint_on_driver(config: joint.JointConfig, driver: DriverConfig) -> joint.JointConfig:
    """The joint config with the driver's architecture, frames and tracks (what `train all` warm-starts from)."""
    same = {name: getattr(driver, name) for name in ("encoder", "hidden", "frame_size", "view_metres",
                                                      "action_repeat", "steer_grip", "car_row", "track", "track_pool",
                                                      "track_seed")}
    return dataclasses.replace(config, driver=dataclasses.replace(config.driver, **same))
