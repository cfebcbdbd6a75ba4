"""Scale-out over CPU host devices, 1 vs 2 forced host devices, timed side by side (compile excluded):
(a) a seed sweep: the strategist's train function vmapped over seeds, the seed axis sharded;
(b) one strategist (single agent): its env batch split with shard_map, one gradient all-reduce per
    minibatch (pit_train.make_train_parts(config, devices=2); it trains what 1 device trains).

    python experiments/bench_sweep.py [--seeds 16] [--updates 60] [--repeats 3] [--rounds 3] [--only envs]

Each device count runs in its own process (XLA fixes the device count at start-up); the figure is env steps/s
of the compiled train call, median of the repeats, and the ratio 2 devices / 1 device.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

CHILD = r"""
import json, statistics, sys, time
import jax
from jaxrace.learn import pit as pit_train
from jaxrace.learn.presets import pit_preset
from jaxrace.sim import strategy
from jaxrace.learn.distributed import seed_keys, seed_mesh
seeds, updates, repeats, devices = (int(a) for a in sys.argv[1:5])
mode, norm, minibatches = sys.argv[5], sys.argv[6], int(sys.argv[7])
config = pit_preset("fast")
import dataclasses
config = dataclasses.replace(config, num_updates=updates, advantage_norm=norm)
if mode == "envs":  # stratified minibatches, so the 2-device run trains what the 1-device run trains
    config = dataclasses.replace(config, ppo=dataclasses.replace(config.ppo, shuffle_blocks=2,
                                                                 num_minibatches=minibatches))
table = strategy.StrategyParams(strategy.default_lap_table())
init, run = pit_train.make_train_parts(config)
if mode == "seeds":
    mesh = seed_mesh(seeds, devices)
    arg = seed_keys(0, seeds, mesh)
    train = jax.jit(jax.vmap(lambda key: run(init(key, table), config.num_updates)))
    count = seeds
else:  # shard_map over the env axis: each device its envs, one gradient all-reduce per minibatch
    init, run = pit_train.make_train_parts(config, devices=devices)
    mesh = pit_train.env_mesh(devices)
    arg = pit_train.shard_runner(jax.jit(init)(jax.random.PRNGKey(0), table), devices)
    train = jax.jit(lambda runner: run(runner, config.num_updates))
    count = 1
compiled = train.lower(arg).compile()
times = []
for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(arg))
    times.append(time.perf_counter() - t0)
wall = statistics.median(times)
print(json.dumps({"devices": len(mesh.devices.flat), "wall_s": wall, "steps_per_s": config.total_steps * count / wall,
                  "times": times}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--updates", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per process")
    parser.add_argument("--rounds", type=int, default=3,
                        help="1-device and 2-device processes alternate this many times (the machine drifts)")
    parser.add_argument("--only", choices=["seeds", "envs"], default=None)
    parser.add_argument("--advantage-norm", choices=["minibatch", "batch"], default="minibatch",
                        help="the strategist's advantage standardisation: per minibatch (default; sharded: two "
                        "more all-reduces a minibatch) or once per update")
    parser.add_argument("--minibatches", type=int, default=16,
                        help="one strategist: minibatches per update (the preset's 16; each is one all-reduce)")
    args = parser.parse_args()
    modes = (("seeds", f"sweep of {args.seeds} seeds"), ("envs", "one strategist, env batch sharded"))
    for mode, label in modes:
        if args.only and mode != args.only:
            continue
        ratios, rates = [], {1: [], 2: []}
        for _ in range(args.rounds):
            rows = {}
            for devices in (1, 2):
                env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}
                out = subprocess.run([sys.executable, "-c", CHILD, str(args.seeds), str(args.updates),
                                      str(args.repeats), str(devices), mode, args.advantage_norm,
                                      str(args.minibatches)], env=env,
                                     capture_output=True, text=True, check=True)
                rows[devices] = json.loads(out.stdout.strip().splitlines()[-1])
                rates[devices].append(rows[devices]["steps_per_s"])
            ratios.append(rows[2]["steps_per_s"] / rows[1]["steps_per_s"])
            print(f"{label}: round {len(ratios)}: 1 device {rows[1]['steps_per_s']:,.0f}, 2 devices "
                  f"{rows[2]['steps_per_s']:,.0f} env steps/s -> {ratios[-1]:.2f}x", flush=True)
        print(f"{label}: median 1 device {statistics.median(rates[1]):,.0f}, 2 devices "
              f"{statistics.median(rates[2]):,.0f} env steps/s; 2 devices / 1 device = "
              f"{statistics.median(ratios):.2f}x (median of {args.rounds} rounds, each the median of "
              f"{args.repeats} calls; {args.updates} updates of the fast preset, advantages standardised per "
              f"{args.advantage_norm}, {args.minibatches} minibatches, compile excluded)", flush=True)


if __name__ == "__main__":
    main()
