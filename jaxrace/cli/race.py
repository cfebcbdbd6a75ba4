"""`jaxrace race`: without --pit the driver alone on held-out tracks against the physical limit; with --pit the
hierarchical race report (jaxrace.cli.race_report)."""

from __future__ import annotations

import sys

from jaxrace.cli.args import UsageError, export_stem, parse_seeds


def run_race(args) -> dict:
    """`jaxrace race`: with --pit, the hierarchical race report; without, the driver alone against the limit."""
    if args.seed is not None and args.seeds is not None:
        raise UsageError("give --seed S or --seeds A-B, not both")
    hierarchical = args.pit is not None
    text = args.seeds if args.seeds is not None else (str(args.seed) if args.seed is not None else
                                                      ("1000" if hierarchical else "1000-1019"))
    seeds = parse_seeds(text)
    laps = args.laps if args.laps is not None else (10 if hierarchical else 3)
    driver = export_stem(args.driver, "--driver")
    if args.cars != 1 and not hierarchical:
        raise UsageError("--cars needs --pit (a multi-car race is a hierarchical race)")
    if not 1 <= args.cars <= 4:
        raise UsageError(f"--cars must be 1 to 4, got {args.cars}")
    if args.cars > 1 and len(seeds) != 1:
        raise UsageError("--cars races one track: give --seed S")
    if args.cars > 1 and getattr(args, "versus", None):
        raise UsageError("--versus belongs to the single-car report, not to a grid race (--cars)")
    if not hierarchical:
        for flag in ("human", "out", "gif", "table", "versus"):
            if getattr(args, flag, None):
                raise UsageError(f"--{flag} needs --pit (it belongs to the hierarchical race report)")
        from jaxrace.race.evaluate import race_export

        summary = race_export(driver, seeds, laps=laps)
        if not args.json:
            print_summary(summary, laps)
        return summary
    from jaxrace.cli import race_report

    return race_report.run_report(args, driver, export_stem(args.pit, "--pit"), seeds, laps)


def print_summary(summary: dict, laps: int) -> None:
    ratio = summary["lap_time_ratio"]
    print(f"race: {summary['tracks']} held-out tracks x {laps} laps, driver {summary['driver']}", file=sys.stdout)
    print(f"  laps completed {100 * summary['completion_rate']:.1f} %  ({summary['crashes']} crashes)")
    mean = summary["mean_lap_time_s"]
    print(f"  mean lap {mean:.2f} s" if mean else "  no lap completed",
          f"| limit (min-curvature) {summary['limit_lap_time_s']:.2f} s"
          + (f" | ratio {ratio:.3f}" if ratio else ""))
