"""`jaxrace render`: a GIF of one lap by the scripted expert and, with --map, the PNG map of the track."""

from __future__ import annotations

from pathlib import Path

from jaxrace.cli.args import UsageError


def render_command(args) -> dict:
    """`jaxrace render`: the lap GIF and, with --map, the track map PNG."""
    out = Path(args.out)
    if out.suffix.lower() != ".gif":
        raise UsageError(f"--out must be a .gif file, got {args.out!r}")
    if args.map is not None and Path(args.map).suffix.lower() != ".png":
        raise UsageError(f"--map must be a .png file, got {args.map!r}")
    if args.size < 32:
        raise UsageError(f"--size must be at least 32, got {args.size}")
    if not args.view > 0 or not args.max_seconds > 0:
        raise UsageError("--view and --max-seconds must be > 0")
    if args.texture < 64 or args.texture & (args.texture - 1):
        raise UsageError(f"--texture must be a power of two >= 64, got {args.texture}")
    for p in (out, Path(args.map) if args.map else None):
        if p is not None and not p.parent.exists():
            raise UsageError(f"folder {str(p.parent)!r} does not exist")
    from jaxrace.sim import render
    from jaxrace.viz.gif import LapVideoConfig, annotate, clock, drive_expert_lap, write_gif
    from jaxrace.viz.plots import write_track_map

    cfg = LapVideoConfig(size=args.size, view_metres=args.view, texture_size=args.texture,
                         frame_every=args.every, max_seconds=args.max_seconds)
    frames, tele, env, state0, params = drive_expert_lap(args.seed, cfg)
    fps = 1.0 / (float(params.race.dt) * cfg.frame_every)
    write_gif(out, annotate(frames, tele, title=f"seed {args.seed}  "), fps)
    result = {
        "gif": str(out),
        "frames": int(len(frames)),
        "lap_completed": bool(tele["laps_done"][-1] >= 1),
        "lap_time_s": float(tele["lap_time"][-1]),
        "fuel_left": float(tele["fuel"][-1]),
        "tire_left": float(tele["tire"][-1]),
        "track_length_m": float(state0.track.length),
    }
    if args.map:
        texel = render.texel_metres(env.config.track, env.config.render_config)
        write_track_map(args.map, state0.track, state0.texture, texel,
                        title=f"seed {args.seed}: {float(state0.track.length):.0f} m lap, "
                              f"pit section {float(state0.track.pit_end - state0.track.pit_start):.0f} m")
        result["map"] = str(args.map)
    print(f"wrote {out} ({result['frames']} frames, lap {clock(result['lap_time_s'])}"
          + (f"), {args.map}" if args.map else ")"))
    return result
