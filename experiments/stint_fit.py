"""The stint race fitted to the full environment: per-compound lap tables measured with a driver, and the fit.

    .venv/bin/python experiments/stint_fit.py [--driver D.npz] [--tracks 8] [--out DIR] [--tables DIR]

Measures a lap table per compound (soft, medium, hard; fresh sets at every grid point, lap 2 of a race from
the grid, race.lap_table) with the scripted expert or a driver export on the same tracks, fits the stint
model's terms to them (race.stint_fit), and writes DIR/fit.json (the fitted StintParams, tank laps, the
residuals, the race parameters they were measured under) and DIR/table_<compound>.json. The stops are priced
as the stint race's defaults (a 20 s stop + the lane's driving, 42 s a tank refuelling, 4 s for the tyres),
the full env's RaceParams refuel_time and tyre_change_time, so that a stop's cost grows with the fuel added.
The tables are measured with the tank and tyres sized per lap (RaceParams.lap_sized_m), as the fitted race is
raced on track, so a tank holds the same laps on every circuit.
`experiments/strategy_spread.py --params DIR/fit.json` then measures how much strategy matters in that race.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from jaxrace.race import stint_fit
from jaxrace.sim import stints
from jaxrace.sim.resources import COMPOUNDS

OUT = pathlib.Path(__file__).parent / "results" / "stint_fit"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--driver", default=None, help="driver export (default: the scripted expert)")
    parser.add_argument("--tracks", type=int, default=8, help="tracks the tables are averaged over (default 8)")
    parser.add_argument("--seed", type=int, default=1000, help="key seed of the track pool (default 1000)")
    parser.add_argument("--out", type=pathlib.Path, default=OUT / "expert", help="folder for fit.json and tables")
    parser.add_argument("--tables", type=pathlib.Path, default=None,
                        help="refit the tables of an earlier run's folder (its table_<compound>.json and sc_lap_s) "
                        "instead of measuring them")
    args = parser.parse_args(argv)

    earlier = tables = sc_lap = None
    if args.tables is not None:  # refit an earlier measurement
        earlier = json.loads((args.tables / "fit.json").read_text())
        if earlier.get("race", {}).get("lap_sized_m") != stint_fit.FIT_RACE["lap_sized_m"]:
            parser.error(f"{args.tables}'s tables were not measured with the tank sized per lap, as the fit's race")
        tables = {c: json.loads((args.tables / f"table_{c}.json").read_text()) for c in COMPOUNDS}
        sc_lap, args.driver, args.tracks, args.seed = (earlier[k] for k in ("sc_lap_s", "driver", "tracks", "seed"))
    report, tables = stint_fit.measure_and_fit(args.driver, tracks=args.tracks, seed=args.seed, tables=tables,
                                               sc_lap_s=sc_lap)
    if earlier is not None:
        report["wall_s"] = earlier["wall_s"]  # the measurement's
    stint_fit.write_fit(args.out, report, tables)
    wall = report["wall_s"]
    p = stints.params_from_dict(report["params"])
    print(f"stint_fit: {report['driver']}, {args.tracks} tracks (seed {args.seed}), wall {wall:.0f} s")
    for i, c in enumerate(COMPOUNDS):
        done = np.mean(tables[c]["completed_fraction"])
        print(f"  {c:<6} pace +{float(p.pace_s[i]):.2f} s, deg {float(p.deg_s[i]):.2f} s per unit wear, cliff below "
              f"{float(p.cliff[i]):.2f}, wear {float(p.wear_per_lap[i]):.3f} a lap | fit RMS "
              f"{report['rms_s'][c]:.3f} s, worst {report['worst_s'][c]:.3f} s | {100 * done:.0f} % of grid laps "
              "completed")
    print(f"  base lap {float(p.base_lap_s):.2f} s, cliff +{float(p.cliff_s):.2f} s at 0, fuel "
          f"{float(p.fuel_mass_s):.2f} s a lap per tank, wear x (1 + {float(p.wear_fuel):.2f} x tanks)")
    print(f"  fuel {report['fuel_per_lap']:.3f} a lap -> tank_laps {report['tank_laps']}; stop lane "
          f"{float(p.lane_loss_s):.1f} s "
          f"+ {float(p.refuel_s):.0f} s a tank + {float(p.tyre_change_s):.0f} s; SC lap {float(p.sc_lap_s):.1f} s")
    stints.validate(p)
    print(f"wrote {args.out / 'fit.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
