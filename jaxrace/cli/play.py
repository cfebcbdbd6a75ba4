"""`jaxrace play`: check the flags, open the window (jaxrace.play), print the summary."""

from __future__ import annotations

import math
import os
from pathlib import Path

from jaxrace import play as play_lib
from jaxrace.cli.args import UsageError
from jaxrace.viz.gif import clock


def run_play(args) -> dict:
    """`jaxrace play`: check the flags, then race (see module docstring). Returns the summary of `play`."""
    seed, laps, scale = int(args.seed), int(args.laps), int(args.scale)
    max_seconds = getattr(args, "max_seconds", None)
    if seed < 0:
        raise UsageError(f"--seed must be >= 0, got {seed}")
    if laps < 1:
        raise UsageError(f"--laps must be >= 1, got {laps}")
    if not 1 <= scale <= 16:
        raise UsageError(f"--scale must be an integer from 1 to 16, got {scale}")
    if max_seconds is not None and not (math.isfinite(max_seconds) and max_seconds > 0):
        raise UsageError(f"--max-seconds must be > 0, got {max_seconds}")
    out = check_out_path(args.out, force=bool(getattr(args, "force", False)))
    try:
        play_lib.import_pygame()
    except ImportError:
        raise UsageError(play_lib.INSTALL_HINT) from None
    result = play_lib.play(seed, laps, max_seconds=max_seconds, out=out, scale=scale)
    if not getattr(args, "json", False):
        print(summary_line(result))
    return result


def check_out_path(out, force: bool = False) -> Path:
    """The CSV path, or UsageError: it exists without force, is a folder, or its folder is missing/read-only."""
    path = Path(out)
    if path.suffix.lower() != ".csv":
        raise UsageError(f"--out must be a .csv file, got {str(out)!r}")
    if path.is_dir():
        raise UsageError(f"--out {str(out)!r} is a folder")
    if path.exists() and not force:
        raise UsageError(f"{str(out)!r} exists; pass --force to overwrite it")
    parent = path.parent
    if not parent.is_dir():
        raise UsageError(f"folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UsageError(f"cannot write {str(out)!r} (no permission)")
    return path


def summary_line(result: dict) -> str:
    times = result["lap_times_s"]
    best = f", best lap {clock(min(times))}" if times else ""
    return (f"play: seed {result['seed']}, {result['laps_completed']}/{result['laps']} laps{best}, "
            f"race {clock(result['race_time_s'])} ({result['ended']}), {result['pit_stops']} stops "
            f"-> {result['csv']}")
