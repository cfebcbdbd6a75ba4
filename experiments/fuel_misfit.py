"""How far a real race's fuel burn strays from the lap table the strategist plans on.

    .venv/bin/python experiments/fuel_misfit.py RACE_JSON [RACE_JSON ...] --driver DRIVER.npz --table LAP_TABLE.json

Reads the laps of every entry of the learned driver in `jaxrace race --pit ... --out DIR` reports (race.json),
and for every green lap without a stop compares the fuel it burnt with what the table predicts at the levels the
lap started at, on a table scaled to the track's length (as the strategist trained across lengths does). Prints
the ratio's spread and how much reserve (in laps of fuel, StrategyConfig.fuel_margin) would have covered each
share of laps and of races: a race is covered when no lap of it burnt more than (1 + margin) x the prediction.
Then each track's own factors beside its length (laps 2-6 of the never-pit entry): fuel, wear and lap time over
the scaled table's, their ranges and the fuel-wear correlation (what StrategyConfig.rate_spread draws from).
Run it on tracks the report does not hold out (e.g. the validation seeds 2000-2019).
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from jaxrace.io.export import load_metadata
from jaxrace.learn.artifacts import saved_track_config
from jaxrace.race.report import held_out_pool
from jaxrace.sim import strategy

TIGHT = 0.3  # fuel at the start of a lap (fraction of a tank) below which the reserve matters


def lap_ratios(report: dict, table: strategy.LapTable, lengths: dict[int, float], table_length: float):
    """{(entry, seed): [(actual / predicted burn, fuel at its start) of each clean lap]}, the learned driver's."""
    out = {}
    for entry in report["entries"]:
        if entry["driver"] != "learned":
            continue
        for race in entry["races"]:
            scale = lengths[race["seed"]] / table_length
            fuel, tire = 1.0, 1.0
            ratios = []
            for lap in race["laps"]:
                if lap["lap_time_s"] is None or lap["lap_time_s"] <= 0 or lap["fuel"] is None:
                    break
                if lap["pit"] or lap.get("safety_car"):
                    fuel, tire = lap["fuel"], lap["tire"]
                    continue
                _, used, _ = table.lookup(np.float32(fuel), np.float32(tire))
                if lap["fuel"] > 0.0:  # a lap that emptied the tank says only that it burnt at least this much
                    ratios.append(((fuel - lap["fuel"]) / (float(used) * scale), fuel))
                fuel, tire = lap["fuel"], lap["tire"]
            out[(entry["name"], race["seed"])] = ratios
    return out


def track_factors(report: dict, table: strategy.LapTable, lengths: dict[int, float], table_length: float):
    """(seed, length factor, fuel, wear and lap-time factors) per track: laps 2-6 of the learned driver's
    never-pit race (green, fuel to spare) over the table scaled to the track's length."""
    entry = next(e for e in report["entries"] if e["name"] == "learned driver + never pit")
    rows = []
    for race in entry["races"]:
        scale = lengths[race["seed"]] / table_length
        fuel, tire = race["laps"][0]["fuel"], race["laps"][0]["tire"]
        ratios = []
        for lap in race["laps"][1:6]:
            lap_time, used, worn = (float(x) * scale for x in table.lookup(np.float32(fuel), np.float32(tire)))
            ratios.append(((fuel - lap["fuel"]) / used, (tire - lap["tire"]) / worn, lap["lap_time_s"] / lap_time))
            fuel, tire = lap["fuel"], lap["tire"]
        rows.append((race["seed"], scale, *np.mean(ratios, axis=0)))
    return np.asarray(rows)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reports", nargs="+", help="race.json files of `jaxrace race --pit ... --out DIR`")
    parser.add_argument("--driver", required=True, help="the driver export the reports raced (its track settings)")
    parser.add_argument("--table", required=True, help="the lap_table.json the strategist plans on")
    args = parser.parse_args()
    saved = json.load(open(args.table))
    table = strategy.lap_table_from_dict(saved["table"])
    meta = load_metadata(args.driver)
    ratios, factors = {}, []
    for path in args.reports:
        report = json.load(open(path))
        pool = held_out_pool(report["seeds"], saved_track_config(meta))
        lengths = dict(zip(report["seeds"], np.asarray(jax.device_get(pool.length)).tolist()))
        ratios.update({(path, *k): v for k, v in lap_ratios(report, table, lengths, saved["lap_length_m"]).items()})
        factors.append(track_factors(report, table, lengths, saved["lap_length_m"]))
    races = [np.asarray(v) for v in ratios.values() if v]
    laps = np.concatenate(races)
    print(f"{len(laps)} clean laps in {len(races)} races: actual / table burn (table scaled to each track's length)")
    # the laps a reserve is for: those started on little fuel, where staying out may not reach the next box
    for label, low in (("every lap", 1.0), (f"laps started below {TIGHT:g} of a tank", TIGHT)):
        ratio = laps[laps[:, 1] <= low, 0]
        worst = np.asarray([r[r[:, 1] <= low, 0].max() for r in races if np.any(r[:, 1] <= low)])
        print(f"  {label}: {len(ratio)} laps  " +
              "  ".join(f"p{q} {np.percentile(ratio, q):.3f}" for q in (1, 10, 50, 90, 99)) +
              f"  max {ratio.max():.3f}; worst of each race: median {np.median(worst):.3f}")
        for margin in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5):
            print(f"    fuel_margin {margin:.2f}: covers {np.mean(ratio <= 1 + margin):6.1%} of these laps, "
                  f"{np.mean(worst <= 1 + margin):6.1%} of races")

    factors = np.concatenate(factors)
    print(f"each track's factors beside its length ({len(factors)} tracks, laps 2-6 without a stop):")
    for seed, scale, fuel, wear, lap in factors:
        print(f"  {int(seed)}  length x{scale:.2f}  fuel x{fuel:.3f}  wear x{wear:.3f}  lap time x{lap:.3f}")
    for i, name in ((2, "fuel"), (3, "wear"), (4, "lap time")):
        print(f"  {name}: {factors[:, i].min():.3f}-{factors[:, i].max():.3f}")
    print(f"  correlation of fuel and wear: {np.corrcoef(factors[:, 2], factors[:, 3])[0, 1]:+.2f}")


if __name__ == "__main__":
    main()
