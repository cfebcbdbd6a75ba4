"""Named configurations of the driver and joint trainers (the strategist's are jaxrace.learn.pit.preset)."""

from __future__ import annotations

import dataclasses

from jaxrace.errors import ConfigError
from jaxrace.learn import joint, ppo
from jaxrace.learn.driver import DriverConfig

DRIVER_PRESETS = ("default", "small", "tiny")
JOINT_PRESETS = ("default", "tiny")
VALIDATION_SEEDS = range(2000, 2010)  # model selection only: never the held-out seeds a report races


def driver_preset(name: str) -> DriverConfig:
    """default: what `make train` runs; small: a few minutes; tiny: seconds (tests)."""
    if name == "default":
        return DriverConfig()
    if name == "small":
        return DriverConfig(num_updates=40, imitation_updates=40, track_pool=16)
    if name == "tiny":
        return DriverConfig(num_envs=8, num_steps=16, action_repeat=4, num_updates=4, updates_per_chunk=2,
                            imitation_updates=4, hidden=32, track_pool=2, max_decisions=200, num_laps=1,
                            ppo=ppo.PPOConfig(learning_rate=2.5e-4, anneal_lr=False, num_epochs=1, num_minibatches=2))
    raise ConfigError(f"preset must be one of {DRIVER_PRESETS}, got {name!r}")


def joint_preset(name: str) -> joint.JointConfig:
    if name == "default":
        return joint.JointConfig()
    if name == "tiny":  # seconds: CI
        driver = dataclasses.replace(
            joint.JointConfig().driver, num_envs=4, num_steps=16, num_updates=4, updates_per_chunk=2,
            track_pool=2, num_laps=2, max_decisions=400, critic_warmup_updates=1,
            ppo=ppo.PPOConfig(learning_rate=2.5e-4, anneal_lr=False, num_epochs=1, num_minibatches=2))
        return joint.JointConfig(driver=driver, pit_updates_start=0)
    raise ConfigError(f"joint preset must be one of {JOINT_PRESETS}, got {name!r}")


def joint_on_driver(config: joint.JointConfig, driver: DriverConfig) -> joint.JointConfig:
    """The joint config with the driver's architecture, frames and tracks (what `train all` warm-starts from)."""
    same = {name: getattr(driver, name) for name in ("encoder", "hidden", "frame_size", "view_metres",
                                                      "action_repeat", "track", "track_pool", "track_seed")}
    return dataclasses.replace(config, driver=dataclasses.replace(config.driver, **same))
