"""`jaxrace train pit`: train the strategist over vmapped seeds, export the best seed, report T_total.

Face layer: flags, the progress bar and files live here; the training itself is jaxrace.pit_train.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from jaxrace.cli import UsageError, check_out_dir

LAYERS = ("driver", "pit", "all", "joint")
PIT_PRESETS = ("fast", "paper")


def _chunk_size(num_updates: int, chunks: int = 10) -> int:
    """The divisor of num_updates nearest num_updates / chunks: equal chunks compile once."""
    target = max(1, num_updates / chunks)
    divisors = [d for d in range(1, num_updates + 1) if num_updates % d == 0]
    return min(divisors, key=lambda d: (abs(math.log(d / target)), d))


def run_train(args) -> dict:
    if args.layer not in LAYERS:
        raise UsageError(f"layer must be one of {LAYERS}, got {args.layer!r}")
    if args.layer == "joint":
        from jaxrace.joint_cli import run_train_joint

        args.out = args.out or "runs/joint"
        check_out_dir(args.out)
        return run_train_joint(args)
    if args.layer in ("driver", "all"):
        from jaxrace.driver_cli import run_train_driver

        if args.out is None:
            args.out = "runs/driver" if args.layer == "driver" else "runs/default"
        check_out_dir(args.out)
        args.preset = args.preset or "default"
        args.eval_seeds = _eval_seeds(args.eval_seeds)
        args.validation_seeds = _eval_seeds(args.validation_seeds) or [2000]
        if args.layer == "driver":
            return run_train_driver(args)
        from jaxrace.driver_cli import run_train_all

        return run_train_all(args)
    args.preset = args.preset or "fast"
    if args.preset not in PIT_PRESETS:
        raise UsageError(f"pit --preset must be one of {PIT_PRESETS}, got {args.preset!r}")
    from jaxrace import export

    out_dir = Path(args.out or "runs")
    check_out_dir(out_dir)
    npz_path, json_path = export.paths_for(out_dir / args.layer)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out {out_dir} exists and is not a directory")
    if not args.force and (npz_path.exists() or json_path.exists()):
        raise UsageError(f"{npz_path} already exists (pass --force to replace it)")
    return _train_pit(args, npz_path)


def _eval_seeds(text: str) -> list[int]:
    from jaxrace.race_cli import parse_seeds

    return parse_seeds(text) if text.strip() else []


def _train_pit(args, npz_path: Path) -> dict:
    from jaxrace import pit_train

    config = pit_train.preset(args.preset, args.reward)
    if args.updates is not None:
        if args.updates < 1:
            raise UsageError(f"--updates must be >= 1 for the strategist, got {args.updates}")
        config = dataclasses.replace(config, num_updates=args.updates)
    return train_pit_to(npz_path.parent, config, table_spec=args.table, seeds=args.seeds, seed=args.seed,
                        preset=args.preset, reward=args.reward, force=args.force, quiet=args.json)


def train_pit_to(out_dir: Path, config, *, table_spec: str, seeds: int, seed: int, preset: str, reward: str,
                 force: bool, quiet: bool) -> dict:
    """Train, export OUT/pit.npz + pit.json, and return the report (printed unless quiet)."""
    import jax
    import numpy as np

    from jaxrace import export

    table, table_name = load_table(table_spec)
    result, params = train_and_compare(config, seeds=seeds, seed=seed, table=table, progress=not quiet)
    result["lap_table"] = table_name
    result.update({"layer": "pit", "preset": preset, "reward": reward})
    best = result["best_seed_index"]
    metadata = {
        "layer": "pit",
        "network": {"class": "PitMLP", "hidden": list(config.hidden), "obs_dim": config.env.obs_dim,
                    "n_actions": 2, "activation": "leaky_relu"},
        "config": export.config_to_dict(config),
        "preset": preset,
        "seed": seed,  # the exported run's key: jax.random.split(PRNGKey(seed), seeds)[seed_index]
        "seed_index": best,
        "seeds": seeds,
        "results": {k: result[k] for k in ("t_total", "gap_to_dp", "learned_per_seed")},
        "lap_table": result["lap_table"],
    }
    best_params = jax.tree_util.tree_map(lambda x: np.asarray(x[best]), params)
    npz, meta = export.save_params(Path(out_dir) / "pit", best_params, metadata, force=force)
    result["out"] = {"params": str(npz), "metadata": str(meta)}
    try:
        from jaxrace import viz

        viz.write_reward_curves(Path(out_dir) / "reward_curves.png", result["reward_per_update"])
        result["out"]["reward_curves"] = str(Path(out_dir) / "reward_curves.png")
    except ImportError:  # matplotlib is the viz extra
        pass
    if not quiet:
        _print_table(result)
    return result


def load_table(spec: str):
    """--table: 'expert' (the packaged table measured on the full env), 'synthetic', or a calibrate JSON."""
    from jaxrace import strategy

    if spec == "expert":
        return strategy.default_lap_table(), f"expert (packaged {strategy.DEFAULT_TABLE})"
    if spec == "synthetic":
        return strategy.synthetic_lap_table(), "synthetic (analytic stand-in)"
    path = Path(spec)
    if not path.is_file():
        raise UsageError(f"--table must be 'expert', 'synthetic' or a JSON from `jaxrace calibrate`; no file {path}")
    try:
        return strategy.lap_table_from_dict(json.loads(path.read_text())["table"]), str(path)
    except (ValueError, KeyError, TypeError) as err:  # JSONDecodeError is a ValueError
        raise UsageError(f"{path} is not a lap table: {err}") from None


def train_and_compare(config, seeds: int = 8, seed: int = 0, table=None, progress: bool = True):
    """Train `seeds` strategists at once, race them and the references; returns (report, seed params).

    Times: compile_s (all programs, compiled concurrently ahead of time), train_s (the update loop
    only, which steps_per_s is measured over), wall_s (everything, compile included).
    """
    import jax
    import numpy as np
    from tqdm import tqdm

    from jaxrace import pit_train, strategy

    start = time.perf_counter()
    table = strategy.default_lap_table() if table is None else table
    init, run = pit_train.make_train_parts(config)
    chunk = _chunk_size(config.num_updates)
    keys = jax.random.split(jax.random.PRNGKey(seed), seeds)

    # XLA compiles each program on one thread; abstract shapes let all three be lowered before anything
    # runs, so they compile side by side.
    init_seeds = jax.jit(jax.vmap(init, in_axes=(0, None)))
    run_chunk = jax.jit(jax.vmap(lambda runner: run(runner, chunk)))
    compare = jax.jit(lambda params, table: pit_train.compare(config, params, table))
    runner_shape = jax.eval_shape(init_seeds, keys, table)
    lowered = [init_seeds.lower(keys, table), run_chunk.lower(runner_shape),
               compare.lower(runner_shape.train_state.params, table)]
    with ThreadPoolExecutor(len(lowered)) as pool:
        init_seeds, run_chunk, compare = pool.map(lambda program: program.compile(), lowered)
    compile_s = time.perf_counter() - start

    train_start = time.perf_counter()
    runner = init_seeds(keys, table)
    greedy, rewards = [], []
    with tqdm(total=config.num_updates, desc=f"train pit ({seeds} seeds)", unit="update", file=sys.stderr,
              leave=False, disable=not progress) as bar:
        for _ in range(config.num_updates // chunk):
            runner, metrics = run_chunk(runner)
            greedy.append(np.asarray(metrics["greedy_t_total"]))  # blocks: the bar shows real progress
            rewards.append(np.asarray(metrics["mean_reward"]))
            bar.update(chunk)
            bar.set_postfix(t_total=f"{greedy[-1][:, -1].mean():.2f}")
    train_s = time.perf_counter() - train_start

    params = runner.train_state.params
    races = jax.tree_util.tree_map(np.asarray, compare(params, table))
    learned, dp, threshold = races["learned"], races["dp_optimal"], races["best_threshold"]
    never, seed_rule = races["never_pit"], races["seed_rule"]
    learned_t = learned.t_total.astype(np.float64)
    best = int(np.argmin(learned_t))
    dp_t = float(dp.t_total)
    curve = np.concatenate(greedy, axis=1).mean(axis=0)
    within = np.flatnonzero(curve <= 1.01 * dp_t)
    wall_s = time.perf_counter() - start
    report = {
        "seeds": seeds,
        "t_total": {
            "learned": float(learned_t.mean()),
            "dp_optimal": dp_t,
            "best_threshold": float(threshold.t_total),
            "never_pit": float(never.t_total),
            "seed_rule": float(seed_rule.t_total),
        },
        "dnf": {
            "learned_seeds": int(np.sum(learned.dnf)),
            "never_pit": bool(never.dnf),
            "best_threshold": bool(threshold.dnf),
            "seed_rule": bool(seed_rule.dnf),
        },
        "gap_to_dp": float(learned_t.mean() / dp_t - 1.0),
        "learned_per_seed": [float(t) for t in learned_t],
        "learned_stops_per_seed": [int(n) for n in learned.stops],
        "best_seed_index": best,
        "best_threshold_theta": float(races["best_threshold_theta"]),
        "plans": {
            "dp_optimal": [int(a) for a in dp.plan],
            "learned_best_seed": [int(a) for a in learned.actions[best]],
            "best_threshold": [int(a) for a in threshold.actions],
        },
        "learning_curve_t_total": [float(t) for t in curve],
        # (seeds, updates): mean reward per decision in each update's rollout (the paper's Fig. 3-4)
        "reward_per_update": np.concatenate(rewards, axis=1).round(5).tolist(),
        # seconds from the start (compile included) until the seed-mean greedy T_total was within 1% of
        # DP, taking updates as evenly spaced over train_s; null if it never was
        "within_1pct_s": (compile_s + train_s * (within[0] + 1) / config.num_updates) if within.size else None,
        "compile_s": compile_s,
        "train_s": train_s,
        "wall_s": wall_s,
        "env_steps": config.total_steps * seeds,
        "steps_per_s": config.total_steps * seeds / train_s,
        "lap_table": "given",
    }
    return report, params


def _print_table(result: dict) -> None:
    t = result["t_total"]
    print(f"pit strategist ({result['preset']} preset, {result['reward']} reward, {result['seeds']} seeds)")
    for name in ("learned", "dp_optimal", "best_threshold", "seed_rule", "never_pit"):
        dnf = " (DNF)" if result["dnf"].get(name) is True else ""
        print(f"  T_total {name:<15} {t[name]:9.2f} s{dnf}")
    print(f"  gap to DP {100 * result['gap_to_dp']:.3f} %   wall {result['wall_s']:.1f} s "
          f"(compile {result['compile_s']:.1f} s)   {result['steps_per_s']:,.0f} env steps/s")
    print(f"  saved {result['out']['params']}")
