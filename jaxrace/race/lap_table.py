"""The lap table the strategist plans over, measured on the full environment.

Flying laps (lap 2 of a race from the grid) of the scripted expert (or of a driver export) over a (fuel x tire)
grid of start levels, averaged over a pool of procedural tracks (jaxrace.sim.lap_timing does the measuring). The
JSON it writes is what `jaxrace train pit --table` reads; the packaged default (jaxrace/data/lap_table_expert.json)
was written so.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from jaxrace.errors import LapTableError, MeasurementError
from jaxrace.io import export
from jaxrace.io.files import atomic_write_text
from jaxrace.learn.artifacts import load_driver, saved_camera
from jaxrace.race import evaluate
from jaxrace.sim import lap_timing, resources, strategy
from jaxrace.sim import track as track_lib
from jaxrace.sim.env import EnvConfig, RaceEnv

DEFAULT_FUEL = (0.05, 0.25, 0.5, 0.75, 1.0)
DEFAULT_TIRE = (0.05, 0.15, 0.25, 0.4, 0.6, 0.8, 1.0)


def measure_table(fuel_grid, tire_grid, *, tracks: int = 8, seed: int = 1000, mode: str = "physical",
                  driver=None, compound: str = "medium", race_overrides: dict | None = None) -> dict:
    """Measure a lap table with the expert, or with a driver export (its greedy pixel policy), on fresh sets
    of `compound` at each grid point. race_overrides: RaceParams fields to change (env.default_params)."""
    fitted = resources.compound_index(compound)  # a bad name fails before anything is compiled


    make_policy, repeat, env_config = None, 1, EnvConfig(resource_mode=mode)
    if driver is not None:
        actor, actor_params, meta = load_driver(Path(driver).with_suffix(""))
        env_config = EnvConfig(resource_mode=mode, **saved_camera(meta))
        repeat = meta["env"]["action_repeat"]
        make_policy = lambda: evaluate.driver_policy(actor, actor_params)
    env = RaceEnv(env_config)
    params = env.default_params(**(race_overrides or {}))
    params = params.replace(resources=params.resources.replace(start_compound=fitted))
    pool = track_lib.generate_pool(jax.random.PRNGKey(seed), tracks, env.config.track)
    start = time.perf_counter()
    measure = jax.jit(lambda pool: lap_timing.measure_lap_grid(env, params, pool, fuel_grid, tire_grid,
                                                              make_policy=make_policy, repeat=repeat))
    grid = jax.tree_util.tree_map(np.asarray, measure(pool))
    pit_loss_source = "measured"
    if driver is not None and not np.isfinite(grid["pit_loss"]):
        # The driver completed no lap with a stop (it never trained on pit stops): the pit-lane loss is then
        # the expert's on the same tracks, and the table says so.
        expert_env = RaceEnv(EnvConfig(resource_mode=mode))
        expert_params = expert_env.default_params(**(race_overrides or {}))
        expert_params = expert_params.replace(resources=expert_params.resources.replace(start_compound=fitted))
        stop = jax.jit(lambda pool: lap_timing.measure_lap_grid(expert_env, expert_params, pool, [0.5, 1.0],
                                                               [0.5, 1.0])["pit_loss"])
        grid["pit_loss"] = np.asarray(stop(pool))
        pit_loss_source = "expert (the driver completed no lap with a stop)"
    wall_s = time.perf_counter() - start
    if not grid["completed"].any():
        raise MeasurementError("the driver completed no flying lap on any track: there is no lap table to measure")
    try:
        table = strategy.lap_table_from_dict(grid)  # validates: a bad measurement fails here, before writing
    except ValueError as err:
        raise LapTableError(f"the measured lap table is not usable ({err})") from None
    return {
        "format": "jaxrace-lap-table/1",
        "driver": "expert" if driver is None else str(driver),
        "resource_mode": mode,
        "compound": compound,
        "track_key_seed": seed,
        "tracks": tracks,
        "lap_length_m": float(grid["lap_length"]),
        "completed_fraction": grid["completed"].tolist(),
        "lap": "lap 2 of a race from the grid, levels set on the grid and again at the line",
        "pit_loss_source": pit_loss_source,
        "table": strategy.lap_table_to_dict(table),
        "versions": export.versions(),
        "wall_s": wall_s,
    }


def write_table(out: Path, report: dict) -> None:
    atomic_write_text(out, json.dumps(report, indent=1) + "\n")
