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
    # with --pit: the strategist's race's laps (10 for a lap-table strategist), decided once it is loaded
    laps = args.laps if args.laps is not None else (None if hierarchical else 3)
    driver = export_stem(args.driver, "--driver")
    if args.cars != 1 and not hierarchical:
        raise UsageError("--cars needs --pit (a multi-car race is a hierarchical race)")
    if not 1 <= args.cars <= 4:
        raise UsageError(f"--cars must be 1 to 4, got {args.cars}")
    if args.cars > 1 and len(seeds) != 1:
        raise UsageError("--cars races one track: give --seed S")
    sc_rate = getattr(args, "sc_rate", None)
    if sc_rate is not None and not 0.0 <= sc_rate <= 1.0:
        raise UsageError(f"--sc-rate must be a probability in [0, 1], got {sc_rate}")
    if sc_rate and not hierarchical:
        raise UsageError("--sc-rate needs --pit (it draws safety cars in the hierarchical race; the driver's own "
                         "check is --safety-car)")
    if args.cars > 1 and getattr(args, "versus", None):
        raise UsageError("--versus belongs to the single-car report, not to a grid race (--cars)")
    if not hierarchical:
        for flag in ("human", "gif", "table", "versus"):
            if getattr(args, flag, None):
                raise UsageError(f"--{flag} needs --pit (it belongs to the hierarchical race report)")
        if getattr(args, "safety_car", False):
            return _delta_check(args, driver, seeds, laps)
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
    if getattr(args, "safety_car", False):
        raise UsageError("--safety-car is the driver's delta check (without --pit)")
    if args.compound:
        raise UsageError("--compound belongs to the driver's race alone (without --pit): the strategist of the "
                         "hierarchical race does not choose compounds yet")
    from jaxrace.cli import race_report

    return race_report.run_report(args, driver, export_stem(args.pit, "--pit"), seeds, laps)


def _delta_check(args, driver, seeds, laps) -> dict:
    if laps < 2:
        raise UsageError("--safety-car puts the safety car out on the second lap: give --laps 2 or more")
    for flag in ("out", "compound"):
        if getattr(args, flag, None):
            raise UsageError(f"--{flag} does not go with --safety-car")
    from jaxrace.race.evaluate import delta_check

    summary = delta_check(driver, seeds, laps=laps, sc_lap=1)
    if not args.json:
        sc, expert = summary["sc_lap_time_s"], summary["expert_sc_lap_time_s"]
        print(f"delta check: {summary['tracks']} held-out tracks x {laps} laps, the safety car out on lap 2 "
              f"(delta {summary['delta_speed_m_s']:.0f} m/s), driver {summary['driver']}")
        print(f"  {summary['violation_s']:.2f} s above the delta in all "
              f"({summary['violation_s_per_sc_lap']:.2f} s per safety-car lap), {summary['crashes']} crashes, "
              f"{summary['sc_laps_completed']}/{summary['tracks']} safety-car laps completed")
        print("  safety-car lap " + (f"{sc:.2f} s" if sc else "not completed") + " | scripted expert "
              + (f"{expert:.2f} s" if expert else "no lap"))
    return summary


def write_driver_files(out: Path, summary: dict, report, track_cfg, seed: int) -> None:
    """OUT/race.json (the summary) and OUT/track_map.png: the first track with the driven path coloured by speed,
    the min-curvature line and the expert's path."""
    import jax

    from jaxrace.io.files import atomic_write_text
    from jaxrace.race.evaluate import raced_track
    from jaxrace.sim import render
    from jaxrace.viz.plots import write_track_map

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "race.json", json.dumps(summary, indent=2) + "\n")
    track = raced_track(seed, track_cfg)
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
