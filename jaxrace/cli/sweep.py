"""`jaxrace sweep`: many seeds of one layer trained at once, vmapped inside one compiled train function, the
seed axis sharded across the CPU host devices (`jax.sharding`); per-seed exports and an aggregate.

    jaxrace sweep --layer pit --seeds 16 --devices 2 --out runs/sweep_pit
    jaxrace sweep --layer driver --seeds 4 --preset tiny --out runs/sweep_driver

Writes OUT/seed_<k>.npz + .json for every seed, OUT/sweep.json (per seed and mean with 95 % CI of the final
figures) and OUT/sweep.png (every seed's learning curve).

Several processes (hosts): `--coordinator HOST:PORT --num-processes N --process-id K` on each (or the
JAXRACE_COORDINATOR / JAXRACE_NUM_PROCESSES / JAXRACE_PROCESS_ID environment variables) call
`jax.distributed.initialize`; the seed axis is then sharded over every process's devices, and process 0 alone
writes the exports, the JSON and the plot. On a SLURM, GPU or TPU cluster, launch one process per host with the
cluster's own launcher (e.g. `srun`), where `jax.distributed.initialize` finds the coordinator itself; on CPU
the processes talk over gloo.
"""

from __future__ import annotations

import json
from pathlib import Path

from jaxrace.cli.args import UsageError, check_out_dir, parse_rates


def run_sweep(args) -> dict:
    out = Path(args.out)
    check_out_dir(out)
    if (out / "sweep.json").exists() and not args.force:
        raise UsageError(f"{out / 'sweep.json'} exists (pass --force to replace it)")
    from jaxrace.cli.args import figures
    from jaxrace.learn.distributed import start_processes
    from jaxrace.pipeline import sweep

    rates = parse_rates(args.lr, 1.0) if args.lr else None
    start_processes(args.coordinator, args.num_processes, args.process_id)
    import jax

    if args.layer == "pit":
        report = sweep.sweep_pit(out, seeds=args.seeds, seed=args.seed, devices=args.devices,
                                 preset=args.preset or "fast", updates=args.updates, table=args.table, rates=rates,
                                 figures=figures())
    else:
        report = sweep.sweep_driver(out, seeds=args.seeds, seed=args.seed, devices=args.devices,
                                    preset=args.preset or "tiny", updates=args.updates,
                                    imitation_updates=args.imitation_updates, figures=figures())
    report["processes"] = jax.process_count()
    if jax.process_index() != 0:  # process 0 writes and reports
        return None
    from jaxrace.io.files import atomic_write_text

    atomic_write_text(out / "sweep.json", json.dumps(report, indent=1, default=float) + "\n")
    if not args.json:
        agg = report["aggregate"]
        print(f"sweep {args.layer}: {report['seeds']} seeds on {report['devices']} device(s), "
              f"{report['wall_s']:.1f} s wall")
        for name, (mean, ci) in agg.items():
            print(f"  {name}: {mean:.3f}" + (f" +- {ci:.3f} (95% CI)" if ci is not None else ""))
        print(f"  wrote {out}/seed_*.npz, sweep.json, sweep.png")
    return report
