"""Scale-out over CPU host devices, 1 vs 2 forced host devices, timed side by side (compile excluded):
(a) a seed sweep: the strategist's train function vmapped over seeds, the seed axis sharded;
(b) one strategist (single agent): its env batch sharded, the gradients all-reduced by XLA.

    python experiments/bench_sweep.py [--seeds 16] [--updates 60] [--repeats 3]

Each device count runs in its own process (XLA fixes the device count at start-up); the figure is env steps/s
of the compiled train call, median of the repeats, and the ratio 2 devices / 1 device.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, statistics, sys, time
import jax
from jaxrace import pit_train, strategy
from jaxrace.sweep import seed_keys, seed_mesh
seeds, updates, repeats, devices = (int(a) for a in sys.argv[1:5])
mode = sys.argv[5]
config = pit_train.preset("fast")
import dataclasses
config = dataclasses.replace(config, num_updates=updates)
table = strategy.default_lap_table()
init, run = pit_train.make_train_parts(config)
if mode == "seeds":
    mesh = seed_mesh(seeds, devices)
    arg = seed_keys(0, seeds, mesh)
    train = jax.jit(jax.vmap(lambda key: run(init(key, table), config.num_updates)))
    count = seeds
else:
    from jaxrace.pit_train import shard_runner
    mesh = seed_mesh(config.num_envs, devices)
    arg = shard_runner(jax.jit(init)(jax.random.PRNGKey(0), table), list(mesh.devices.flat))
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
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    for mode, label in (("seeds", f"sweep of {args.seeds} seeds"), ("envs", "one strategist, env batch sharded")):
        rows = []
        for devices in (1, 2):
            env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}
            out = subprocess.run([sys.executable, "-c", CHILD, str(args.seeds), str(args.updates),
                                  str(args.repeats), str(devices), mode], env=env, capture_output=True, text=True,
                                 check=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(f"{label}: {rows[-1]['devices']} device(s) {rows[-1]['steps_per_s']:,.0f} env steps/s "
                  f"(median of {args.repeats}: {rows[-1]['wall_s']:.2f} s)", flush=True)
        print(f"{label}: 2 devices / 1 device = {rows[1]['steps_per_s'] / rows[0]['steps_per_s']:.2f}x "
              f"({args.updates} updates of the fast preset, compile excluded)", flush=True)


if __name__ == "__main__":
    main()
