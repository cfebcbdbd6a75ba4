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
import time
from pathlib import Path

from jaxrace.cli import UsageError, check_out_dir


def start_processes(args) -> None:
    """jax.distributed.initialize from the flags or JAXRACE_* environment, if several processes are asked for."""
    import os

    coordinator = args.coordinator or os.environ.get("JAXRACE_COORDINATOR")
    count = args.num_processes or int(os.environ.get("JAXRACE_NUM_PROCESSES", "1"))
    index = args.process_id if args.process_id is not None else int(os.environ.get("JAXRACE_PROCESS_ID", "0"))
    if count == 1 and coordinator is None:
        return
    if coordinator is None or count < 2 or not 0 <= index < count:
        raise UsageError("several processes need --coordinator HOST:PORT, --num-processes N >= 2 and "
                         "--process-id K in [0, N)")
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # cross-process collectives on CPU
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=count, process_id=index)


def seed_mesh(num_seeds: int, devices: int):
    """A 1-D mesh over the seed axis: with one process, as many host devices as divide the seeds (1 if none);
    with several, every device of every process (the seeds must divide over them)."""
    import jax
    import numpy as np
    from jax.sharding import Mesh

    if jax.process_count() > 1:
        available = jax.devices()
        if num_seeds % len(available):
            raise UsageError(f"--seeds {num_seeds} must divide over the {len(available)} devices of "
                             f"{jax.process_count()} processes")
        return Mesh(np.array(available), ("seed",))
    available = jax.devices("cpu")[: max(1, devices)]
    count = max(d for d in range(1, len(available) + 1) if num_seeds % d == 0)
    return Mesh(available[:count], ("seed",))


def seed_keys(seed: int, num_seeds: int, mesh, repeat: int = 1):
    """The seeds' keys (tiled `repeat` times, once per hyperparameter value) as one global array sharded over
    the mesh (each process supplies its own shards)."""
    import jax
    import numpy as np

    keys = np.tile(np.asarray(jax.random.split(jax.random.PRNGKey(seed), num_seeds)), (repeat, 1))
    return global_array(keys, mesh)


def global_array(values, mesh):
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    sharding = NamedSharding(mesh, PartitionSpec("seed"))
    return jax.make_array_from_callback(values.shape, sharding, lambda index: values[index])


def parse_rates(text, default: float) -> list[float]:
    """--lr '3e-3,6e-3' -> [0.003, 0.006]; none given: the preset's rate."""
    if not text:
        return [default]
    try:
        rates = [float(x) for x in text.split(",")]
    except ValueError:
        raise UsageError(f"--lr must be comma-separated positive numbers, got {text!r}") from None
    if any(not r > 0 for r in rates):
        raise UsageError(f"--lr must be comma-separated positive numbers, got {text!r}")
    return rates


def gather(tree):
    """Every leaf of a (possibly multi-process) result as a full numpy array on every process."""
    import jax
    import numpy as np

    if jax.process_count() == 1:
        return jax.tree_util.tree_map(np.asarray, tree)
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def run_sweep(args) -> dict:
    out = Path(args.out)
    check_out_dir(out)
    if (out / "sweep.json").exists() and not args.force:
        raise UsageError(f"{out / 'sweep.json'} exists (pass --force to replace it)")
    start_processes(args)
    import jax

    report = sweep_pit(args, out) if args.layer == "pit" else sweep_driver(args, out)
    report["processes"] = jax.process_count()
    if jax.process_index() != 0:  # process 0 writes and reports
        return None
    (out / "sweep.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    if not args.json:
        agg = report["aggregate"]
        print(f"sweep {args.layer}: {report['seeds']} seeds on {report['devices']} device(s), "
              f"{report['wall_s']:.1f} s wall")
        for name, (mean, ci) in agg.items():
            print(f"  {name}: {mean:.3f}" + (f" +- {ci:.3f} (95% CI)" if ci is not None else ""))
        print(f"  wrote {out}/seed_*.npz, sweep.json, sweep.png")
    return report


def _aggregate(values: dict) -> dict:
    from jaxrace.race_eval import mean_ci95

    return {name: mean_ci95([float(v) for v in vals]) for name, vals in values.items()}


def sweep_pit(args, out: Path) -> dict:
    import dataclasses

    import jax
    import numpy as np

    from jaxrace import export, pit_train, viz
    from jaxrace.train_cli import load_table

    table, table_name = load_table(args.table)
    try:
        config = pit_train.preset(args.preset or "fast")
    except ValueError as err:
        raise UsageError(str(err)) from None
    if args.updates is not None:
        config = dataclasses.replace(config, num_updates=args.updates)
    rates = parse_rates(args.lr, config.ppo.learning_rate)
    runs = len(rates) * args.seeds  # run r: rate rates[r // seeds], seed r % seeds
    mesh = seed_mesh(runs, args.devices)
    start = time.perf_counter()
    init, run = pit_train.make_train_parts(config, lr_axis=True)
    train = jax.jit(jax.vmap(lambda key, scale: run(init(key, table, scale), config.num_updates)))
    keys = seed_keys(args.seed, args.seeds, mesh, repeat=len(rates))
    scales = np.repeat(np.asarray(rates, np.float32) / config.ppo.learning_rate, args.seeds)
    runner, metrics = train(keys, global_array(scales, mesh))
    races = jax.jit(lambda p: pit_train.compare(config, p, table))(runner.train_state.params)
    params, races, metrics = gather((runner.train_state.params, races, metrics))
    wall = time.perf_counter() - start
    writer = jax.process_index() == 0
    if writer:
        out.mkdir(parents=True, exist_ok=True)
    dp = float(races["dp_optimal"].t_total)
    learned = races["learned"].t_total.astype(float)
    reward = np.asarray(metrics["mean_reward"])[:, -1]
    curves = np.asarray(metrics["greedy_t_total"])  # (runs, updates)
    groups = []
    for i, rate in enumerate(rates):
        runs_of_rate = slice(i * args.seeds, (i + 1) * args.seeds)
        prefix = "" if len(rates) == 1 else f"lr_{rate:g}_"
        for k in range(args.seeds if writer else 0):
            r = i * args.seeds + k
            export.save_params(out / f"{prefix}seed_{k}", jax.tree_util.tree_map(lambda x, r=r: x[r], params), {
                "layer": "pit", "network": {"class": "PitMLP", "hidden": list(config.hidden),
                                            "obs_dim": config.env.obs_dim, "n_actions": 2},
                "config": export.config_to_dict(config), "learning_rate": rate, "seed": args.seed,
                "seed_index": k, "lap_table": table_name, "t_total": float(learned[r])}, force=True)
        t, g = learned[runs_of_rate], 100 * (learned[runs_of_rate] / dp - 1)
        groups.append({"learning_rate": rate, "per_seed": {"t_total_s": t.tolist(), "gap_to_dp_pct": g.tolist(),
                                                           "final_reward": reward[runs_of_rate].tolist()},
                       "aggregate": _aggregate({"t_total_s": t, "gap_to_dp_pct": g,
                                                "final_reward": reward[runs_of_rate]})})
    if writer:
        viz.write_sweep_curves(out / "sweep.png", curves, "greedy T_total on the lap table (s)", reference=dp,
                               reference_label=f"DP optimum {dp:.2f} s",
                               groups=[f"lr {r:g}" for r in rates] if len(rates) > 1 else None)
    report = {
        "layer": "pit", "seeds": args.seeds, "devices": len(mesh.devices.flat), "lap_table": table_name,
        "dp_optimal_s": dp, "best_threshold_s": float(races["best_threshold"].t_total),
        "wall_s": wall, "env_steps": config.total_steps * runs, "steps_per_s": config.total_steps * runs / wall,
        **{k: groups[0][k] for k in ("per_seed", "aggregate")},
    }
    if len(rates) > 1:
        report["learning_rates"] = groups
        report["aggregate"] = {f"lr {g['learning_rate']:g} {name}": v for g in groups
                               for name, v in g["aggregate"].items()}
    return report


def sweep_driver(args, out: Path) -> dict:
    import dataclasses

    import jax
    import numpy as np

    from jaxrace import export, train, viz
    from jaxrace.driver_cli import driver_metadata, driver_preset

    config = driver_preset(args.preset or "tiny")
    overrides = {k: v for k, v in (("num_updates", args.updates), ("imitation_updates", args.imitation_updates))
                 if v is not None}
    try:
        config = dataclasses.replace(config, **overrides)
    except ValueError as err:
        raise UsageError(str(err)) from None
    mesh = seed_mesh(args.seeds, args.devices)
    start = time.perf_counter()
    runner, metrics = jax.jit(jax.vmap(train.make_train(config)))(seed_keys(args.seed, args.seeds, mesh))
    actors, metrics = gather((runner.train_state.params["actor"], metrics))
    wall = time.perf_counter() - start
    writer = jax.process_index() == 0
    if writer:
        out.mkdir(parents=True, exist_ok=True)
    for k in range(args.seeds if writer else 0):
        actor = jax.tree_util.tree_map(lambda x, k=k: x[k], actors)
        export.save_params(out / f"seed_{k}", actor, {**driver_metadata(config, args.seed), "seed_index": k},
                           force=True)
    phase = "ppo" if "ppo" in metrics else "imitation"
    per_chunk = metrics[phase]  # (seeds, chunks, updates per chunk)
    returns = per_chunk["episode_return"].mean(-1)
    last = per_chunk["lap_time"][:, -1]  # NaN where a chunk completed no lap
    counts = np.isfinite(last).sum(-1)
    lap_time = np.where(counts > 0, np.nansum(last, axis=-1) / np.maximum(counts, 1), np.nan)
    if writer:
        viz.write_sweep_curves(out / "sweep.png", returns, f"mean episode return per chunk ({phase})")
    decisions = args.seeds * (config.imitation_updates + config.num_updates) * config.num_envs * config.num_steps
    return {
        "layer": "driver", "seeds": args.seeds, "devices": len(mesh.devices.flat),
        "per_seed": {"final_return": returns[:, -1].tolist(), "final_lap_time_s": lap_time.tolist()},
        "aggregate": _aggregate({"final_return": returns[:, -1],
                                 **({"final_lap_time_s": lap_time} if np.all(np.isfinite(lap_time)) else {})}),
        "wall_s": wall, "decisions": decisions, "decisions_per_s": decisions / wall,
        "note": "T_total of each seed's driver: race its seed_<k>.npz with `jaxrace race --pit`",
    }
