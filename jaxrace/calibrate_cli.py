"""`jaxrace calibrate`: measure the lap table the strategist plans over, on the full environment.

Flying laps of the scripted expert over a (fuel x tire) grid of start levels, averaged over a pool of
procedural tracks (jaxrace.sim.calibrate does the measuring). The JSON it writes is what `jaxrace train pit
--table` reads; the packaged default (jaxrace/data/lap_table_expert.json) was written by this command.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from jaxrace.cli import UsageError

DEFAULT_FUEL = "0.05,0.25,0.5,0.75,1"
DEFAULT_TIRE = "0.05,0.15,0.25,0.4,0.6,0.8,1"


def parse_levels(text: str, name: str) -> list[float]:
    try:
        levels = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{name} must be comma-separated numbers, got {text!r}") from None
    if len(levels) < 2 or any(b <= a for a, b in zip(levels, levels[1:])) or levels[0] < 0 or levels[-1] > 1:
        raise UsageError(f"{name} must hold >= 2 strictly ascending levels in [0, 1], got {text!r}")
    return levels


def run_calibrate(args) -> dict:
    fuel_grid = parse_levels(args.fuel_grid, "--fuel-grid")
    tire_grid = parse_levels(args.tire_grid, "--tire-grid")
    out = Path(args.out)
    if out.exists() and not args.force:
        raise UsageError(f"{out} already exists (pass --force to replace it)")
    if out.parent.exists() and not out.parent.is_dir():
        raise UsageError(f"{out.parent} is not a directory")

    import jax
    import numpy as np

    from jaxrace import export, strategy
    from jaxrace.sim import calibrate
    from jaxrace.sim import track as tracks
    from jaxrace.sim.env import EnvConfig, RaceEnv

    env = RaceEnv(EnvConfig(resource_mode=args.mode))
    params = env.default_params()
    pool = tracks.generate_pool(jax.random.PRNGKey(args.seed), args.tracks, env.config.track)
    start = time.perf_counter()
    measure = jax.jit(lambda pool: calibrate.measure_lap_grid(env, params, pool, fuel_grid, tire_grid))
    grid = jax.tree_util.tree_map(np.asarray, measure(pool))
    wall_s = time.perf_counter() - start
    table = strategy.lap_table_from_dict(grid)  # validates: a bad measurement fails here, before writing
    report = {
        "format": "jaxrace-lap-table/1",
        "driver": "expert",
        "resource_mode": args.mode,
        "track_key_seed": args.seed,
        "tracks": args.tracks,
        "lap_length_m": float(grid["lap_length"]),
        "completed_fraction": grid["completed"].tolist(),
        "table": strategy.lap_table_to_dict(table),
        "versions": export.versions(),
        "wall_s": wall_s,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(report, indent=1) + "\n")
    tmp.replace(out)
    if not args.json:
        _print_grid(grid, wall_s, out)
    return {k: v for k, v in report.items() if k != "versions"} | {"out": str(out)}


def _print_grid(grid, wall_s: float, out: Path) -> None:
    tires = grid["tire_grid"]
    print(f"lap time (s), expert flying laps, mean over tracks; rows fuel, columns tire  [{wall_s:.1f} s]")
    print("fuel\\tire " + "".join(f"{w:>8.2f}" for w in tires))
    for f, row in zip(grid["fuel_grid"], grid["lap_time"]):
        print(f"{f:>9.2f} " + "".join(f"{t:>8.2f}" for t in row))
    print(f"fuel per lap {grid['fuel_used'].min():.3f}-{grid['fuel_used'].max():.3f}, "
          f"tire per lap {grid['tire_used'].min():.3f}-{grid['tire_used'].max():.3f}, "
          f"pit lane loss {float(grid['pit_loss']):.2f} s + {float(grid['pit_time']):.0f} s stop")
    print(f"wrote {out}")
