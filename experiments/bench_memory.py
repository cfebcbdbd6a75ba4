"""Resident memory across many compiled chunks of the driver's host loop (it must stay flat).

    python experiments/bench_memory.py [--chunks 120] [--preset tiny]

Runs the same compiled chunk the `jaxrace train driver` host loop runs, the runner carried from call to call,
metrics pulled to the host each time (as the loop does), and prints the process's resident set size (RSS)
every 10 chunks. Flat means: after the first chunks (compile, caches) RSS stops growing.
"""

from __future__ import annotations

import argparse
import os
import time


def rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chunks", type=int, default=120)
    parser.add_argument("--preset", default="tiny", choices=["tiny", "small", "default"])
    args = parser.parse_args()

    import jax
    import numpy as np

    from jaxrace.learn import driver as train
    from jaxrace.learn.presets import driver_preset

    config = driver_preset(args.preset)
    trainer = train.make_trainer(config)
    env_params = trainer.env_params()
    profiles = trainer.profiles(env_params)
    runner = trainer.with_optimizer(trainer.init(jax.random.PRNGKey(0), env_params), imitation=False)
    compiled = trainer.make_chunk(imitation=False).lower(runner, env_params, profiles, 0).compile()
    rows = []
    start = time.perf_counter()
    for index in range(1, args.chunks + 1):
        runner, metrics = compiled(runner, env_params, profiles, index)
        jax.tree_util.tree_map(lambda x: np.asarray(x).mean(), metrics)
        if index == 1 or index % 10 == 0:
            rows.append((index, rss_mb()))
            print(f"chunk {index:4d}  RSS {rows[-1][1]:8.1f} MB  ({time.perf_counter() - start:6.1f} s)", flush=True)
    tenth = next(mb for i, mb in rows if i >= 10)
    print(f"RSS growth from chunk 10 to chunk {rows[-1][0]}: {rows[-1][1] - tenth:+.1f} MB "
          f"({100 * (rows[-1][1] / tenth - 1):+.2f} %), preset {args.preset}, "
          f"{config.updates_per_chunk} updates per chunk")


if __name__ == "__main__":
    main()
