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
    from jaxrace.cli import check_out_dir

    check_out_dir(out.parent)

    report = measure_table(fuel_grid, tire_grid, tracks=args.tracks, seed=args.seed, mode=args.mode,
                           driver=getattr(args, "driver", None))
    write_table(out, report)
    if not args.json:
        _print_grid(report, out)
    return {k: v for k, v in report.items() if k != "versions"} | {"out": str(out)}


def measure_table(fuel_grid, tire_grid, *, tracks: int = 8, seed: int = 1000, mode: str = "physical",
                  driver=None) -> dict:
    """Measure a lap table with the expert, or with a driver export (its greedy pixel policy)."""
    import jax
    import numpy as np

    from jaxrace import export, strategy
    from jaxrace.sim import calibrate
    from jaxrace.sim import track as track_lib
    from jaxrace.sim.env import EnvConfig, RaceEnv

    make_policy, repeat, env_config = None, 1, EnvConfig(resource_mode=mode)
    if driver is not None:
        from jaxrace import evaluate
        from jaxrace.race_cli import load_driver

        actor, actor_params, meta = load_driver(Path(driver).with_suffix(""))
        env_config = EnvConfig(resource_mode=mode, frame_size=meta["env"]["frame_size"],
                               view_metres=meta["env"]["view_metres"])
        repeat = meta["env"]["action_repeat"]
        make_policy = lambda: evaluate.driver_policy(actor, actor_params)
    env = RaceEnv(env_config)
    params = env.default_params()
    pool = track_lib.generate_pool(jax.random.PRNGKey(seed), tracks, env.config.track)
    start = time.perf_counter()
    measure = jax.jit(lambda pool: calibrate.measure_lap_grid(env, params, pool, fuel_grid, tire_grid,
                                                              make_policy=make_policy, repeat=repeat))
    grid = jax.tree_util.tree_map(np.asarray, measure(pool))
    pit_loss_source = "measured"
    if driver is not None and not np.isfinite(grid["pit_loss"]):
        # The driver completed no lap with a stop (it never trained on pit stops): the pit-lane loss is then
        # the expert's on the same tracks, and the table says so.
        expert_env = RaceEnv(EnvConfig(resource_mode=mode))
        expert_params = expert_env.default_params()
        stop = jax.jit(lambda pool: calibrate.measure_lap_grid(expert_env, expert_params, pool, [0.5, 1.0],
                                                               [0.5, 1.0])["pit_loss"])
        grid["pit_loss"] = np.asarray(stop(pool))
        pit_loss_source = "expert (the driver completed no lap with a stop)"
    wall_s = time.perf_counter() - start
    if not grid["completed"].any():
        raise UsageError("the driver completed no flying lap on any track: there is no lap table to measure")
    try:
        table = strategy.lap_table_from_dict(grid)  # validates: a bad measurement fails here, before writing
    except ValueError as err:
        raise UsageError(f"the measured lap table is not usable ({err})") from None
    return {
        "format": "jaxrace-lap-table/1",
        "driver": "expert" if driver is None else str(driver),
        "resource_mode": mode,
        "track_key_seed": seed,
        "tracks": tracks,
        "lap_length_m": float(grid["lap_length"]),
        "completed_fraction": grid["completed"].tolist(),
        "pit_loss_source": pit_loss_source,
        "table": strategy.lap_table_to_dict(table),
        "versions": export.versions(),
        "wall_s": wall_s,
    }


def write_table(out: Path, report: dict) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(report, indent=1) + "\n")
    tmp.replace(out)


def _print_grid(report: dict, out: Path) -> None:
    import numpy as np

    t = {k: np.asarray(v) for k, v in report["table"].items()}
    print(f"lap time (s), flying laps of {report['driver']}, mean over {report['tracks']} tracks; rows fuel, "
          f"columns tire  [{report['wall_s']:.1f} s]")
    print("fuel\\tire " + "".join(f"{w:>8.2f}" for w in t["tire_grid"]))
    for f, row in zip(t["fuel_grid"], t["lap_time"]):
        print(f"{f:>9.2f} " + "".join(f"{x:>8.2f}" for x in row))
    print(f"fuel per lap {t['fuel_used'].min():.3f}-{t['fuel_used'].max():.3f}, "
          f"tire per lap {t['tire_used'].min():.3f}-{t['tire_used'].max():.3f}, "
          f"pit lane loss {float(t['pit_loss']):.2f} s + {float(t['pit_time']):.0f} s stop")
    print(f"wrote {out}")
