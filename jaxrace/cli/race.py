"""`jaxrace race`: without --pit the driver alone on held-out tracks against the physical limit and the scripted
expert (with --out: race.json and the first track's map, the driven path coloured by speed); with --pit the
hierarchical race report (jaxrace.cli.race_report)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from jaxrace.cli.args import UsageError, check_out_dir, export_stem, parse_seeds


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
        for flag in ("human", "gif", "table", "versus"):
            if getattr(args, flag, None):
                raise UsageError(f"--{flag} needs --pit (it belongs to the hierarchical race report)")
        out = Path(args.out) if args.out else None
        if out is not None:
            check_out_dir(out)
            if (out / "race.json").exists() and not args.force:
                raise UsageError(f"{out / 'race.json'} exists (pass --force to replace it)")
        from jaxrace.race.evaluate import race_export_report

        summary, report, track_cfg = race_export_report(driver, seeds, laps=laps,
                                                        compound=args.compound or "medium")
        if out is not None:
            summary = summary | {"track_map": str(out / "track_map.png")}
            write_driver_files(out, summary, report, track_cfg, seeds[0])
        if not args.json:
            print_summary(summary, laps)
        return summary
    if args.compound:
        raise UsageError("--compound belongs to the driver's race alone (without --pit): the strategist of the "
                         "hierarchical race does not choose compounds yet")
    from jaxrace.cli import race_report

    return race_report.run_report(args, driver, export_stem(args.pit, "--pit"), seeds, laps)


def write_driver_files(out: Path, summary: dict, report, track_cfg, seed: int) -> None:
    """OUT/race.json (the summary) and OUT/track_map.png: the first track with the driven path coloured by speed,
    the min-curvature line and the expert's path."""
    import jax

    from jaxrace.io.files import atomic_write_text
    from jaxrace.race.evaluate import held_out_track
    from jaxrace.sim import render
    from jaxrace.viz.plots import write_track_map

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "race.json", json.dumps(summary, indent=2) + "\n")
    track = held_out_track(seed, track_cfg)
    view = render.RenderConfig()
    texture = jax.jit(render.build_texture, static_argnums=(1, 2))(track, track_cfg, view)
    first = jax.tree_util.tree_map(lambda x: x[0], report)
    laps = [t for t in summary["per_track"]["lap_times_s"][0] if t > 0]
    title = (f"track {seed}: driver {len(laps)} laps" + (f", best {min(laps):.2f} s" if laps else "")
             + f" | min-curvature limit {summary['per_track']['limit_lap_time_s'][0]:.2f} s")
    write_track_map(out / "track_map.png", track, texture, render.texel_metres(track_cfg, view), title,
                    driven=(first.path[:, :2], first.path[:, 2]),
                    lines=(("min-curvature line", first.line, dict(color="white", lw=1.0, ls="--")),
                           ("scripted expert", first.expert_path, dict(color="black", lw=0.8, alpha=0.7))))


def print_summary(summary: dict, laps: int) -> None:
    ratio = summary["lap_time_ratio"]
    print(f"race: {summary['tracks']} held-out tracks x {laps} laps, driver {summary['driver']}, "
          f"{summary.get('compound', 'medium')} tyres", file=sys.stdout)
    print(f"  laps completed {100 * summary['completion_rate']:.1f} %  ({summary['crashes']} crashes)")
    mean = summary["mean_lap_time_s"]
    print(f"  mean lap {mean:.2f} s" if mean else "  no lap completed",
          f"| limit (min-curvature) {summary['limit_lap_time_s']:.2f} s"
          + (f" | ratio {ratio:.3f}" if ratio else ""))
    expert, vs_expert = summary["expert_lap_time_s"], summary["lap_time_ratio_expert"]
    print(f"  min-time limit {summary['min_time_limit_s']:.2f} s | centreline limit "
          f"{summary['centreline_limit_lap_time_s']:.2f} s | scripted expert "
          + (f"{expert:.2f} s" if expert else "no lap")
          + (f" (driver / expert {vs_expert:.3f})" if vs_expert else ""))
    if "track_map" in summary:
        print(f"  track map: {summary['track_map']}")
