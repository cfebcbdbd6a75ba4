"""`jaxrace calibrate`: measure a lap table (jaxrace.race.lap_table), write it, print the grid.

Command modules import the library inside their run function: `--help` and bad flags answer before jax loads."""

from __future__ import annotations

from pathlib import Path

from jaxrace.cli.args import UsageError, check_out_dir, parse_levels

DEFAULT_FUEL = "0.05,0.25,0.5,0.75,1"  # the grid of jaxrace.race.lap_table, as flags
DEFAULT_TIRE = "0.05,0.15,0.25,0.4,0.6,0.8,1"


def run_calibrate(args) -> dict:
    fuel_grid = parse_levels(args.fuel_grid, "--fuel-grid")
    tire_grid = parse_levels(args.tire_grid, "--tire-grid")
    out = Path(args.out)
    if out.exists() and not args.force:
        raise UsageError(f"{out} already exists (pass --force to replace it)")
    check_out_dir(out.parent)
    from jaxrace.race.lap_table import measure_table, write_table

    report = measure_table(fuel_grid, tire_grid, tracks=args.tracks, seed=args.seed, mode=args.mode,
                           driver=getattr(args, "driver", None))
    write_table(out, report)
    if not args.json:
        _print_grid(report, out)
    return {k: v for k, v in report.items() if k != "versions"} | {"out": str(out)}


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
