"""Races in fixed blocks (jaxrace.race.blocks) against one batch of every race, side by side in one run on the
same driver export: what a track's result depends on, and what the blocks cost.

"one batch" is the same code with each call of `in_blocks` given one block of all its races and no tail, so every
race (and every track's generation) goes in one vmapped batch, as the reports raced before the blocks.

- spread: the driver alone on `--seeds` (3 laps, the crash census's races): each track's mean flying lap when it
  is raced alone, among the first 20 and among 40, both ways. One batch moves it with the others; blocks do not.
- place: one track's race copied into every place of one block (the census's 3-lap race of the driver), with the
  block's tail of padding lanes and without it (BLOCK_TAIL = 0): which places differ from the first.
- time: the census of 200 tracks (one batch of 50 at a time before, so `--census-batch 50`), one track's
  `race_export` (its limits included) and a 3-lap race report on 20 tracks (`hierarchical_report`, 14 entries),
  blocks against one batch and against blocks without their tail, median of `--repeats`.

    .venv/bin/python experiments/bench_blocks.py [--driver experiments/pretrained/racing/driver] [--only spread]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path


def timed(fn):
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--driver", default="experiments/pretrained/racing/driver", help="driver export stem")
    parser.add_argument("--pit", default="experiments/pretrained/racing/pit", help="strategist export stem")
    parser.add_argument("--seeds", type=int, default=1000, help="the first of 40 consecutive track seeds")
    parser.add_argument("--alone", type=int, default=4, help="tracks raced alone, one at a time")
    parser.add_argument("--repeats", type=int, default=2, help="timed runs of each setting (median)")
    parser.add_argument("--census-batch", type=int, default=50, help="the census's batch before the blocks")
    parser.add_argument("--only", choices=("spread", "place", "time"), help="only one of the three checks")
    args = parser.parse_args()

    import numpy as np

    from jaxrace.race import blocks, evaluate, pair_report

    stem = Path(args.driver)
    block, tail = blocks.RACE_BLOCK, blocks.BLOCK_TAIL

    import jax

    from jaxrace.race import report

    def one_batch_of_all(program, batched, *shared, block=None, tail=None, on_block=None, size=None):
        races = {np.shape(x)[0] for x in jax.tree_util.tree_leaves(batched)}.pop()
        return blocks.in_blocks(program, batched, *shared, block=size or races, tail=0, on_block=on_block)

    def way(one_batch, size, fn):
        """fn() with every in_blocks of the races one batch of all its races (or of `size`), or as it is
        (one_batch False), or in blocks without their tail (one_batch "no tail")."""
        if one_batch == "no tail":
            try:
                blocks.BLOCK_TAIL = 0
                return fn()
            finally:
                blocks.BLOCK_TAIL = tail
        if not one_batch:
            return fn()
        patched = lambda *a, **k: one_batch_of_all(*a, **k, size=size)  # noqa: E731
        try:
            evaluate.in_blocks = report.in_blocks = patched
            return fn()
        finally:
            evaluate.in_blocks = report.in_blocks = blocks.in_blocks

    def flying(seeds, one_batch):
        census = way(one_batch, None, lambda: evaluate.crash_census(stem, seeds))
        return np.array([np.nan if t is None else t for t in census["flying_lap_s"]])

    if args.only in (None, "spread"):
        seeds = list(range(args.seeds, args.seeds + 40))
        for one_batch in (True, False):
            name = "one batch" if one_batch else f"blocks of {block}"
            among40 = flying(seeds, one_batch)
            among20 = flying(seeds[:20], one_batch)
            alone = np.array([flying([s], one_batch)[0] for s in seeds[:args.alone]])
            d20 = np.abs(among20 - among40[:20])
            d1 = np.abs(alone - among40[:args.alone])
            print(f"{name}: mean flying lap, first 20 tracks raced among 20 vs among 40: max |diff| "
                  f"{np.nanmax(d20):.4f} s, tracks differing {int((d20 > 0).sum())}/20, unfinished "
                  f"{int(np.isnan(among20).sum())} vs {int(np.isnan(among40[:20]).sum())}; first {args.alone} alone vs "
                  f"among 40: max |diff| {np.nanmax(d1):.4f} s, differing {int((d1 > 0).sum())}/{args.alone}",
                  flush=True)
    if args.only in (None, "place"):
        for seed in range(args.seeds, args.seeds + args.alone):
            for mode in ("no tail", False):
                laps = flying([seed] * block, mode)
                differ = [i for i in range(block) if not np.array_equal(laps[i], laps[0], equal_nan=True)]
                name = "without the tail" if mode else f"with a tail of {tail}"
                print(f"track {seed}, its race in each of the {block} places of a block {name}: "
                      f"{len(differ)} places differ from the first {differ} (flying laps "
                      f"{sorted({round(float(x), 4) for x in laps})} s)", flush=True)
    if args.only in ("spread", "place"):
        return

    census_seeds = list(range(2000, 2200))
    runs = {
        "crash census, 200 tracks x 3 laps": lambda one_batch: way(
            one_batch, args.census_batch, lambda: evaluate.crash_census(stem, census_seeds)),  # 4 x 50, as it was
        "race_export, 1 track x 3 laps": lambda one_batch: way(
            one_batch, None, lambda: evaluate.race_export(stem, [args.seeds], laps=3)),
        "race report, 20 tracks x 3 laps, 14 entries": lambda one_batch: way(
            one_batch, None, lambda: pair_report.hierarchical_report(stem, Path(args.pit),
                                                                        list(range(args.seeds, args.seeds + 20)), 3)),
    }
    for name, run in runs.items():
        times = {}
        for one_batch in (True, "no tail", False):
            run(one_batch)  # compile (and fill the persistent cache) outside the timing
            times[one_batch] = [timed(lambda r=run, o=one_batch: r(o))[0] for _ in range(args.repeats)]
        old, bare, new = (statistics.median(times[k]) for k in (True, "no tail", False))
        runs_of = lambda k, ts=times: ", ".join(f"{t:.1f}" for t in ts[k])  # noqa: E731
        print(f"{name}: blocks {new:.1f} s, blocks without the tail {bare:.1f} s, one batch {old:.1f} s; ratios "
              f"{new / old:.2f}x one batch, {new / bare:.2f}x no tail (runs {runs_of(False)} | {runs_of('no tail')} | "
              f"{runs_of(True)})", flush=True)


if __name__ == "__main__":
    main()
