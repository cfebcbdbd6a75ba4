"""A strategist training run: `seeds` strategists trained at once (vmapped), raced against the exact DP optimum
and the fixed rules on the lap table, the best seed exported as OUT/pit.npz + .json."""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import numpy as np

from jaxrace.io import export
from jaxrace.learn import artifacts, loop
from jaxrace.learn import pit as pit_train
from jaxrace.sim import strategy


def _chunk_size(num_updates: int, chunks: int = 10) -> int:
    """The divisor of num_updates nearest num_updates / chunks: equal chunks compile once."""
    target = max(1, num_updates / chunks)
    divisors = [d for d in range(1, num_updates + 1) if num_updates % d == 0]
    return min(divisors, key=lambda d: (abs(math.log(d / target)), d))


def train_pit(out_dir: Path, config, *, table_spec: str, seeds: int, seed: int, preset: str, reward: str,
              force: bool, callbacks=(), figures=None) -> dict:
    """Train `seeds` strategists, export the best as OUT/pit.npz + pit.json, and return the report."""
    table, table_name = artifacts.load_table(table_spec)
    result, params = train_and_compare(config, seeds=seeds, seed=seed, table=table, callbacks=callbacks)
    result["lap_table"] = table_name
    result.update({"layer": "pit", "preset": preset, "reward": reward})
    best = result["best_seed_index"]
    metadata = artifacts.pit_metadata(
        config.hidden, config.env.obs_dim, config, preset=preset,
        seed=seed,  # the exported run's key: jax.random.split(PRNGKey(seed), seeds)[seed_index]
        seed_index=best, seeds=seeds, results={k: result[k] for k in ("t_total", "gap_to_dp", "learned_per_seed")},
        lap_table=result["lap_table"])
    best_params = jax.tree_util.tree_map(lambda x: np.asarray(x[best]), params)
    npz, meta = export.save_params(Path(out_dir) / "pit", best_params, metadata, force=force)
    result["out"] = {"params": str(npz), "metadata": str(meta)}
    if figures is not None:
        figures.reward_curves(Path(out_dir) / "reward_curves.png", result["reward_per_update"])
        result["out"]["reward_curves"] = str(Path(out_dir) / "reward_curves.png")
    return result


def train_and_compare(config, seeds: int = 8, seed: int = 0, table=None, callbacks=()):
    """Train `seeds` strategists at once, race them and the references; returns (report, seed params).

    callbacks: `on_start(total_updates, 0, [])`, then `on_chunk(row, runner)` after every chunk of updates, where
    row = {"update", "t_total" (the seed-mean greedy T_total)} (jaxrace.learn.loop's protocol).
    Times: compile_s (all programs, compiled concurrently ahead of time), train_s (the update loop
    only, which steps_per_s is measured over), wall_s (everything, compile included).
    """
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
    env_params = strategy.StrategyParams(table)
    runner_shape = jax.eval_shape(init_seeds, keys, env_params)
    lowered = [init_seeds.lower(keys, env_params), run_chunk.lower(runner_shape),
               compare.lower(runner_shape.train_state.params, table)]
    with ThreadPoolExecutor(len(lowered)) as pool:
        init_seeds, run_chunk, compare = pool.map(lambda program: program.compile(), lowered)
    compile_s = time.perf_counter() - start

    train_start = time.perf_counter()
    runner = init_seeds(keys, env_params)
    greedy, rewards = [], []
    loop.notify(callbacks, "on_start", config.num_updates, 0, [])
    for index in range(config.num_updates // chunk):
        runner, metrics = run_chunk(runner)
        greedy.append(np.asarray(metrics["greedy_t_total"]))  # blocks: progress is real
        rewards.append(np.asarray(metrics["mean_reward"]))
        loop.notify(callbacks, "on_chunk", {"update": (index + 1) * chunk, "t_total": float(greedy[-1][:, -1].mean())},
                   runner)
    loop.notify(callbacks, "on_end", [])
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
