"""What a tyre compound and the fuel aboard do to a lap of the full env (physical mode), on held-out tracks:
- the car's limit: the min-curvature line's forward-backward lap time with each compound's grip (fresh, and
  at the tyre level of half its life to the cliff) and with each fuel load carried;
- driven: the scripted expert (which drives to the grip its tyres give, on a speed plan made for a full tank)
  from the grid, its flying-lap time, tyre life used and fuel burnt per lap, for each compound and start load.

    python experiments/compound_effects.py [--seeds 1000-1019] [--laps 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.race.evaluate import held_out_track
from jaxrace.sim import expert, reference, resources
from jaxrace.sim.env import EnvConfig, RaceEnv

FUELS = (0.6, 0.8, 1.0)  # start loads the expert races 3 laps on (it burns ~0.17 of a tank a lap)
LIMIT_FUELS = (0.0, 0.5, 1.0)


def with_load(params, load_sensitivity: float):
    return params.replace(resources=dataclasses.replace(params.resources, load_sensitivity=load_sensitivity))


def run(seeds, laps: int, load_sensitivity: float = 0.0):
    env = RaceEnv(EnvConfig())
    base = with_load(env.default_params(num_laps=laps), load_sensitivity)
    steps = int(laps * 60.0 / float(base.race.dt))  # ample for laps of < 60 s
    pool = jax.jit(jax.vmap(lambda s: held_out_track(s, env.config.track)))(jnp.asarray(seeds))

    @jax.jit
    def race(track, compound, fuel):
        params = base.replace(resources=dataclasses.replace(base.resources, start_compound=compound, start_fuel=fuel))
        _, state = env.reset_on_track(jax.random.PRNGKey(0), track, params)
        profile = expert.speed_profile(track, params)

        def body(state, _):
            _, state, _, _, info = env.step(jax.random.PRNGKey(0), state, expert.expert_action(state, params,
                                                                                             profile), params)
            return state, (info["lap_completed"][0], info["lap_time"][0], info["tire"][0], info["fuel"][0])

        final, (done, lap_time, tire, fuel_left) = jax.lax.scan(body, state, None, steps)
        # per lap: its time, and the tyre and fuel levels where it ended
        order = jnp.argsort(~done, stable=True)[:laps]
        return (lap_time[order], tire[order], fuel_left[order], final.race.laps_done[0], final.race.crashed[0])

    per_track = jax.vmap(race, in_axes=(0, None, None))
    rows = []
    cases = [(c, 1.0) for c in resources.COMPOUNDS] + [("medium", f) for f in FUELS if f != 1.0]
    for name, fuel in cases:
        lap_time, tire, fuel_left, done, crashed = jax.tree_util.tree_map(
            np.asarray, per_track(pool, resources.compound_index(name), fuel))
        ok = (done >= laps) & ~crashed
        flying = lap_time[ok, 1:].mean()
        tyre_per_lap = (tire[ok, :-1] - tire[ok, 1:]).mean()
        fuel_per_lap = (fuel_left[ok, :-1] - fuel_left[ok, 1:]).mean()
        rows.append(dict(compound=name, fuel=fuel, flying=flying, tyre=tyre_per_lap, burn=fuel_per_lap,
                         finished=int(ok.sum())))
    return rows


def limits(seeds, load_sensitivity: float = 0.0):
    """{(compound, tire, fuel): mean limit lap (s)} on the min-curvature line of each track."""
    env = RaceEnv(EnvConfig())
    params = with_load(env.default_params(), load_sensitivity)
    pool = jax.jit(jax.vmap(lambda s: held_out_track(s, env.config.track)))(jnp.asarray(seeds))
    lines = jax.jit(jax.vmap(reference.min_curvature_offsets))(pool)

    @jax.jit
    def lap(track, alpha, compound, tire, fuel):
        grip = reference.limit_grip(track, params, tire, compound=compound, fuel=fuel)
        return reference.line_lap_time(track, alpha, params, grip, fuel)

    table, p = {}, params.resources
    for name in resources.COMPOUNDS:
        c = resources.compound_index(name)
        half_life = 1.0 - 0.5 * (1.0 - (p.cliff_at + p.compound_cliff_shift[c]))
        for tire in (1.0, half_life):
            for fuel in LIMIT_FUELS:
                table[(name, tire, fuel)] = float(jnp.mean(jax.vmap(lap, (0, 0, None, None, None))(
                    pool, lines, c, tire, fuel)))
    return table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1000-1019", help="held-out track seeds, a-b")
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--load-sensitivity", type=float, default=0.0,
                    help="ResourceParams.load_sensitivity to measure with (default: the env's, 0)")
    args = ap.parse_args(argv)
    lo, hi = (int(x) for x in args.seeds.split("-"))
    seeds = list(range(lo, hi + 1))
    start = time.perf_counter()
    rows = run(seeds, args.laps, args.load_sensitivity)
    table = limits(seeds, args.load_sensitivity)
    medium = next(r for r in rows if r["compound"] == "medium" and r["fuel"] == 1.0)
    print(f"compound_effects: the scripted expert, {len(seeds)} held-out tracks ({args.seeds}) x {args.laps} laps "
          f"from the grid, physical mode, load sensitivity {args.load_sensitivity:g}; flying laps = laps "
          f"2..{args.laps}")
    print(f"{'compound':8} {'start fuel':>10} {'flying lap':>11} {'vs medium':>10} {'tyre/lap':>9} "
          f"{'laps to cliff':>13} {'fuel/lap':>9} finished")
    p = resources.ResourceParams()
    for r in rows:
        c = resources.compound_index(r["compound"])
        cliff = p.cliff_at + p.compound_cliff_shift[c]
        print(f"{r['compound']:8} {r['fuel']:>10.1f} {r['flying']:>10.2f}s {r['flying'] - medium['flying']:>+9.2f}s "
              f"{r['tyre']:>9.3f} {(1 - cliff) / r['tyre']:>13.1f} {r['burn']:>9.3f} {r['finished']:>3}/{len(seeds)}")
    fuels = [r for r in rows if r["compound"] == "medium"]
    fuels.sort(key=lambda r: r["fuel"])
    slope = np.polyfit([r["fuel"] for r in fuels], [r["flying"] for r in fuels], 1)[0]
    loads = ", ".join(f"{r['fuel']:.1f}" for r in fuels)
    print(f"fuel mass: {slope / 10:+.3f} s per lap per 10 % of a tank (least squares over start loads {loads}; "
          f"{p.fuel_mass:.0f} kg a full tank)")
    ref = table[("medium", 1.0, 1.0)]
    print(f"\nthe limit (min-curvature line, FB profile), mean over the tracks; vs fresh mediums on a full tank, "
          f"{ref:.2f} s:")
    print(f"{'compound':8} {'tyre level':>10} " + " ".join(f"{'fuel ' + format(f, '.1f'):>14}" for f in LIMIT_FUELS))
    for name, tire, fuel in table:
        if fuel == LIMIT_FUELS[0]:
            cells = [table[(name, tire, f)] for f in LIMIT_FUELS]
            print(f"{name:8} {tire:>10.3f} " + " ".join(f"{c:>7.2f}s {c - ref:>+5.2f}" for c in cells))
    per10 = (table[("medium", 1.0, 1.0)] - table[("medium", 1.0, 0.0)]) / 10
    print(f"fuel mass at the limit: {per10:+.3f} s per lap per 10 % of a tank")
    print(f"wall {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
