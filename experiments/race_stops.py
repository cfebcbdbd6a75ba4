"""Drivers over a race distance with a stop: the 10-lap races the driver selection runs (the packaged expert
table's DP plan, one stop), on any tracks, with where each car that did not finish went out.

    .venv/bin/python experiments/race_stops.py DRIVER [DRIVER ...] [--seeds 1000-1019] [--laps 10] [--json]

For each driver: races finished, the mean T_total over the tracks every driver finished, and per track the
outcome, laps completed, stops and, for a car that did not finish, how far past the line and past the pit exit
it went out (a crash just after a stop shows as a short distance past the pit exit on the lap after it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def race(stem: Path, seeds: list[int], laps: int) -> list[dict]:
    """Per track: the selection's race (report.race_plan) and, for a car that did not finish, where it went out."""
    from jaxrace.io.export import load_metadata
    from jaxrace.learn.artifacts import saved_track_config
    from jaxrace.race import report

    raced = report.race_plan(stem, seeds, laps)
    pool = report.held_out_pool(seeds, saved_track_config(load_metadata(stem)))
    length, pit_end = np.asarray(pool.length), np.asarray(pool.pit_end)
    rows = []
    for t, seed in enumerate(seeds):
        out = raced["outcome"][t] != "finished"
        at = raced["progress_m"][t] % length[t]
        rows.append({"seed": seed, "outcome": raced["outcome"][t], "laps_done": raced["laps_done"][t],
                     "stops": raced["stops"][t], "t_total_s": raced["t_total_s"][t],
                     "out_at_m": round(float(at), 1) if out else None,
                     "past_pit_exit_m": round(float((at - pit_end[t]) % length[t]), 1) if out else None})
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("drivers", nargs="+", help="driver exports (.npz)")
    parser.add_argument("--seeds", default="1000-1019", help="track seeds, A-B or a comma list")
    parser.add_argument("--laps", type=int, default=10)
    parser.add_argument("--json", action="store_true", help="one JSON object on the last line")
    args = parser.parse_args(argv)
    from jaxrace.cli.args import parse_seeds

    seeds = parse_seeds(args.seeds)
    results = {d: race(Path(d).with_suffix(""), seeds, args.laps) for d in args.drivers}
    common = [i for i in range(len(seeds)) if all(r[i]["t_total_s"] is not None for r in results.values())]
    summary = {}
    for name, rows in results.items():
        finished = sum(r["outcome"] == "finished" for r in rows)
        mean = float(np.mean([rows[i]["t_total_s"] for i in common])) if common else None
        summary[name] = {"finished": finished, "races": len(rows), "mean_t_total_s_common": mean, "per_track": rows}
        print(f"{name}: {finished}/{len(rows)} finished, mean T_total {mean:.2f} s on the {len(common)} tracks all "
              f"finished" if mean is not None else f"{name}: {finished}/{len(rows)} finished")
        for r in rows:
            if r["outcome"] != "finished":
                print(f"  track {r['seed']}: {r['outcome']} on lap {r['laps_done'] + 1} ({r['stops']} stops), "
                      f"{r['out_at_m']} m past the line, {r['past_pit_exit_m']} m past the pit exit")
    if args.json:
        print(json.dumps({"seeds": [seeds[0], seeds[-1]], "laps": args.laps, "common_tracks": len(common),
                          "drivers": summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
