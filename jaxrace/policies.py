"""Trained policies as library objects: `load(name_or_path) -> Policy`, greedy and jittable.

    policy = jaxrace.policies.load("racing")
    env, params = jaxrace.make(policy.env_id, **policy.env_overrides)   # the env it was trained in
    carry = policy.init_carry(1)
    obs, state = env.reset(key, params)
    carry, action = policy.act(carry, obs[None])                        # a batch of one
    obs, state, reward, terminated, truncated, info = env.step(key, state, action[0], params)

A name is one of `available()` (the curated exports under experiments/pretrained/ of a source checkout, or of
the folder $JAXRACE_PRETRAINED); a path is any driver or strategist export (`.npz` with its `.json`). A driver
decides every `action_repeat` physics steps; `env_overrides` carries that, so one env step is one decision.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import jax.numpy as jnp

from jaxrace.errors import ExportError
from jaxrace.io import export
from jaxrace.learn.artifacts import (
    is_stint_pit,
    load_driver,
    load_pit,
    load_table,
    saved_camera,
    saved_track_config,
    stint_race,
)
from jaxrace.learn.distributions import squashed_gaussian
from jaxrace.learn.networks import ResetLSTM, box_state_input, to_env_action
from jaxrace.sim import stints, strategy
from jaxrace.sim.track import TrackConfig

CURATED = {
    "racing": ("racing/driver", "the racing driver (`make train`'s preset): pixels + HUD -> steer, throttle, brake"),
    "racing/joint": ("racing/joint/driver", "the racing driver trained together with its strategist"),
    "racing/pit": ("racing/pit", "the lap-table strategist of the racing driver (Strategy-v0: box or stay out)"),
    "long": ("long/driver", "the long preset's driver: the fastest shipped driver on held-out tracks"),
    "stints": ("stints/driver", "the racing driver fine-tuned on every compound (the stint race's driver)"),
    "stints/pit": ("stints/pit", "the stint-race strategist: when to stop, which compound, how much fuel"),
}


def pretrained_dir() -> Path:
    """Where the curated exports live: $JAXRACE_PRETRAINED, else experiments/pretrained of this checkout."""
    env = os.environ.get("JAXRACE_PRETRAINED")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "experiments" / "pretrained"


def available() -> dict:
    """{name: what it is} of the curated exports."""
    return {name: about for name, (_, about) in CURATED.items()}


@dataclasses.dataclass(frozen=True, eq=False)
class Policy:
    """A trained driver or strategist. `act(carry, obs) -> (carry, action)` is greedy (the distribution's mode)
    and pure: jit it, vmap it, scan it. obs has a leading batch axis (B, ...) and carry comes from
    `init_carry(B)`; the strategist's carry is empty."""

    kind: str  # "driver" | "strategist"
    env_id: str  # the registered env it acts in
    env_overrides: dict  # jaxrace.make(env_id, **env_overrides) rebuilds the env it was trained in
    network: Any
    params: Any
    metadata: dict
    source: str

    def init_carry(self, batch: int = 1):
        if self.kind == "driver":
            return ResetLSTM.initial_carry(batch, self.network.hidden)
        return ()

    def act(self, carry, obs, box=None):
        """Driver: obs (B, H, W, 3) uint8 frames -> (carry, (B, 4) env actions); `box` (B,) or None is passed
        through as the action's box request (and read by a driver that takes it as an input). Strategist:
        obs (B, obs_dim) -> (carry, (B,) int32 actions)."""
        if self.kind == "strategist":
            logits, _ = self.network.apply(self.params, obs)
            return carry, jnp.argmax(logits, axis=-1).astype(jnp.int32)
        batch = obs.shape[0]
        called = jnp.zeros((batch,)) if box is None else jnp.asarray(box, jnp.float32)
        extra = box_state_input(jnp.zeros((batch,), bool), called, self.network.extra_inputs)
        carry, mean, log_std = self.network.apply(self.params, carry, obs[None], jnp.zeros((1, batch), bool),
                                                  extra[None])
        action = squashed_gaussian(mean[0], log_std).mode()
        return carry, to_env_action(action, called.astype(action.dtype))

    def __repr__(self) -> str:
        return f"Policy({self.kind}, {self.env_id}, from {self.source})"


def _stem(name_or_path) -> tuple[Path, str]:
    key = str(name_or_path)
    if key in CURATED:
        stem = pretrained_dir() / CURATED[key][0]
        if not stem.with_suffix(".npz").is_file():
            raise ExportError(f"the pretrained policy {key!r} is not in {pretrained_dir()} (set JAXRACE_PRETRAINED "
                              f"to a folder with the curated exports, or pass an export's path)")
        return stem, key
    path = Path(key)
    stem = path.with_suffix("") if path.suffix in (".npz", ".json") else path
    if not stem.with_suffix(".npz").is_file():
        raise ExportError(f"no policy {key!r}: a name is one of {', '.join(CURATED)}; a path is a driver or "
                          f"strategist export (.npz with its .json)")
    return stem, str(stem.with_suffix(".npz"))


def _driver(stem: Path, source: str) -> Policy:
    actor, params, meta = load_driver(stem)
    overrides = {**saved_camera(meta), "action_repeat": int(meta["env"].get("action_repeat", 1))}
    track = saved_track_config(meta)
    if track != TrackConfig():
        overrides["track"] = track
    return Policy("driver", "Race-v0", overrides, actor, params, meta, source)


def _differs(config, default) -> dict:
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
            if getattr(config, f.name) != getattr(default, f.name)}


def _strategist(stem: Path, source: str) -> Policy:
    network, params, meta = load_pit(stem, stints_ok=True)
    if is_stint_pit(meta):
        config, race = stint_race(meta)
        defaults = stints.default_params()
        overrides = _differs(config, stints.StintConfig())
        overrides.update({f.name: getattr(race, f.name) for f in dataclasses.fields(race)
                          if not bool(jnp.all(getattr(race, f.name) == getattr(defaults, f.name)))})
        return Policy("strategist", "Stint-v0", overrides, network, params, meta, source)
    fields = dict(meta.get("config", {}).get("env") or {})
    if "length_scale" in fields:
        fields["length_scale"] = tuple(fields["length_scale"])
    try:
        config = strategy.StrategyConfig(**fields)
    except (TypeError, ValueError) as err:
        raise ExportError(f"{stem}: the strategist's race does not load: {err}") from None
    if config.obs_dim != meta["network"]["obs_dim"]:
        raise ExportError(f"{stem}: reads {meta['network']['obs_dim']} numbers, not the lap-level race's "
                          f"{config.obs_dim} (a strategist trained together with a driver races with it)")
    overrides = _differs(config, strategy.StrategyConfig())
    table = stem.parent / "lap_table.json"
    if table.is_file():
        overrides["table"] = load_table(str(table))[0]
    return Policy("strategist", "Strategy-v0", overrides, network, params, meta, source)


def load(name_or_path) -> Policy:
    """The Policy of a curated name (`available()`) or of an export's path. Raises ExportError."""
    stem, source = _stem(name_or_path)
    layer = export.load_metadata(stem).get("layer")
    if layer == "driver":
        return _driver(stem, source)
    if layer == "pit":
        return _strategist(stem, source)
    raise ExportError(f"{stem}.json is neither a driver nor a strategist export (layer {layer!r})")

