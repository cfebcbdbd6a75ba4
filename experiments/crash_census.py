"""Driver exports raced on many tracks, to count crashes where twenty held-out races cannot.

    .venv/bin/python experiments/crash_census.py D1 [D2 ...] [--seeds 3000-3199] [--laps 3] [--json]

Each driver races alone as a race starts (the grid, a full tank, fresh mediums), greedy, `--laps` laps on every
track of `--seeds` (held_out_track: the tracks of the report's kind). No expert and no limit lines are computed,
so 200 tracks take ~45 s a driver on 2 cores. Prints, per driver: the races crashed (and which), the laps
completed, and the mean flying lap (laps 2..n) over the tracks every driver given finished, so the paces are
paired. A crash rate of 2 % a race is one crash in 50: twenty 3-lap races see none two times in three, which is
why a census on a few hundred tracks of their own (not the held-out seeds) is what tells candidates apart.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np

from jaxrace.cli.args import parse_seeds
from jaxrace.race import evaluate


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("drivers", nargs="+", type=pathlib.Path, help="driver exports (stem or .npz)")
    parser.add_argument("--seeds", default="3000-3199", help="track seeds (default 3000-3199, none of the report's)")
    parser.add_argument("--laps", type=int, default=3, help="laps a race (default 3)")
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = parser.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    if args.laps < 2:
        parser.error("--laps must be >= 2: the paired pace is of flying laps")
    runs = []
    for d in args.drivers:
        start = time.perf_counter()
        runs.append({"driver": str(d), **evaluate.crash_census(d.with_suffix("") if d.suffix == ".npz" else d, seeds,
                                                                args.laps), "wall_s": time.perf_counter() - start})
    finished_all = np.all([[t is not None for t in r["flying_lap_s"]] for r in runs], axis=0)
    rows = []
    for r in runs:
        paired = [t for t, ok in zip(r["flying_lap_s"], finished_all) if ok]
        rows.append({**{k: v for k, v in r.items() if k != "flying_lap_s"}, "paired_tracks": len(paired),
                     "paired_flying_lap_s": float(np.mean(paired)) if paired else None})
        pace = f"{rows[-1]['paired_flying_lap_s']:.3f} s" if paired else "-"
        print(f"{r['driver']}: crashed {r['crashed']}/{len(seeds)} races, {r['laps_completed_pct']:.1f} % of laps, "
              f"flying lap {pace} on the {len(paired)} tracks all finished ({r['wall_s']:.0f} s); crashed on "
              f"{r['crashed_seeds']}")
    if args.json:
        print(json.dumps({"seeds": [seeds[0], seeds[-1]], "laps": args.laps, "drivers": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
