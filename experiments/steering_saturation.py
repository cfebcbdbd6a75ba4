"""How often drivers steer at full lock, brake there, and ask the tyres for more than the grip.

    .venv/bin/python experiments/steering_saturation.py D1 [D2 ...] [--seeds 2000-2049] [--laps 3]

Each driver races alone on every track of `--seeds` as `experiments/crash_census.py` does (the grid, a full
tank, fresh mediums, greedy). Over the decisions of every race until it ends, it prints the share with
|steer| > 0.9 and > 0.7, the share braking (> 0.5) with |steer| > 0.7, the mean slide (friction demand past
the grip, as a share of it) and the share of decisions sliding. With speed-sensitive steering (the racing
presets, steer_grip 1.5) steering past ~0.67 asks more than the grip: the cornering takes the whole friction
circle, the brakes do nothing, and the car runs wide. Why PPO's crashes look like this: ppo_safety/README.md.
"""

from __future__ import annotations

import argparse
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.cli.args import parse_seeds
from jaxrace.race import evaluate
from jaxrace.sim.env import EnvConfig, RaceEnv


def saturation(stem: pathlib.Path, seeds: list[int], laps: int, batch: int = 50) -> dict:
    actor, actor_params, meta = evaluate.load_driver(stem)
    track_cfg = evaluate.saved_track_config(meta)
    env = RaceEnv(EnvConfig(num_cars=1, track=track_cfg, **evaluate.saved_camera(meta)))
    params = env.default_params(num_laps=laps)
    repeat = meta["env"]["action_repeat"]
    decisions = int(laps * 96.0 / (params.race.dt * repeat))

    def steer_brake_slide(state, action, next_state):
        return jnp.stack([action[0, 0], action[0, 2], next_state.car.slide[0]])

    def one(seed):
        act, carry = evaluate.driver_policy(actor, actor_params)
        state, _, rows = evaluate.drive(env, act, carry, params, evaluate.held_out_track(seed, track_cfg),
                                        laps=laps, repeat=repeat, decisions=decisions, record=steer_brake_slide)
        return state.race.crashed[0], rows

    race = jax.jit(jax.vmap(one))
    parts = [jax.device_get(race(jnp.asarray(seeds[i:i + batch]))) for i in range(0, len(seeds), batch)]
    crashed = np.concatenate([p[0] for p in parts])
    rows = np.concatenate([p[1] for p in parts])
    live = ~np.isnan(rows[..., 0])  # NaN once the race is over
    steer, brake, slide = (np.abs(rows[..., 0])[live], rows[..., 1][live], rows[..., 2][live])
    return {"crashed": int(crashed.sum()), "lock_0.9": float(np.mean(steer > 0.9)),
            "lock_0.7": float(np.mean(steer > 0.7)), "brake_at_lock": float(np.mean((brake > 0.5) & (steer > 0.7))),
            "mean_slide": float(slide.mean()), "sliding": float(np.mean(slide > 0.0))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("drivers", nargs="+", type=pathlib.Path, help="driver exports (stem or .npz)")
    parser.add_argument("--seeds", default="2000-2049", help="track seeds (default 2000-2049)")
    parser.add_argument("--laps", type=int, default=3, help="laps a race (default 3)")
    args = parser.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    print(f"{len(seeds)} tracks x {args.laps} laps; shares of the decisions of every race until it ends")
    print(f"{'driver':<40} {'crashed':>7} {'|s|>0.9':>8} {'|s|>0.7':>8} {'brake@lock':>10} {'sliding':>8} "
          f"{'mean slide':>10}")
    for d in args.drivers:
        r = saturation(d.with_suffix("") if d.suffix == ".npz" else d, seeds, args.laps)
        print(f"{str(d):<40} {r['crashed']:>7} {r['lock_0.9']:>8.4f} {r['lock_0.7']:>8.4f} {r['brake_at_lock']:>10.4f} "
              f"{r['sliding']:>8.4f} {r['mean_slide']:>10.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
