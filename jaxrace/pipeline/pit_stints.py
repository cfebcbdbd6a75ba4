"""A strategist training run on the stint race (sim.stints): `seeds` strategists trained at once (vmapped, one
jitted loop), scored with the exact references on the same sampled races, the best seed exported as
OUT/pit.npz + .json."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from jaxrace.io import export
from jaxrace.learn import artifacts, loop, pit_stints
from jaxrace.learn import pit as pit_train
from jaxrace.pipeline.pit import _chunk_size
from jaxrace.sim import stints


def train_stint_pit(out_dir: Path | None, config: pit_train.PitTrainConfig, *, seeds: int = 8, seed: int = 0,
                    races: int = 1000, force: bool = False, callbacks=(), params: stints.StintParams | None = None,
                    devices: int = 1, env_race: dict | None = None) -> dict:
    """Train, score on `races` sampled races, export the best seed (out_dir None: no export); the report dict.
    params: the race's traced numbers (default: stints.default_params()). devices: CPU host devices to split
    the seeds over (each trains its own seeds, nothing is exchanged; the result is the same on any count).
    env_race: the full env's RaceParams fields of a fitted race (race.stint_fit.load_fit_race), recorded in the
    export for its races on track.

    callbacks: jaxrace.learn.loop's protocol, row = {"update", "t_total"} (the seed-mean greedy T_total on the
    trainer's fixed evaluation races). t_total: mean T_total (s) over the scored races of the learned seeds
    (`learned`: their mean; `learned_per_seed`) and of every reference; gaps are fractions of race time."""
    start = time.perf_counter()
    stint = config.stint
    env = stints.StintEnv(stint)
    params = env.default_params() if params is None else params
    stints.validate(params)
    init, run = pit_train.make_train_parts(config, env=env)
    chunk = _chunk_size(config.num_updates)
    keys = jax.random.split(jax.random.PRNGKey(seed), seeds)
    init_seeds = jax.jit(jax.vmap(init, in_axes=(0, None)))
    run_chunk = jax.jit(jax.vmap(lambda runner: run(runner, chunk)))
    runner = init_seeds(keys, params)
    if devices > 1:
        runner = jax.device_put(runner, _seed_sharding(devices, seeds))
    run_chunk = run_chunk.lower(runner).compile()
    compile_s = time.perf_counter() - start

    train_start = time.perf_counter()
    curve, rewards = [], []
    loop.notify(callbacks, "on_start", config.num_updates, 0, [])
    for index in range(config.num_updates // chunk):
        runner, metrics = run_chunk(runner)
        curve.append(np.asarray(metrics["greedy_t_total"]).mean(axis=0))  # blocks: progress is real
        rewards.append(np.asarray(metrics["mean_reward"]))
        loop.notify(callbacks, "on_chunk", {"update": (index + 1) * chunk, "t_total": float(curve[-1][-1])}, runner)
    loop.notify(callbacks, "on_end", [])
    train_s = time.perf_counter() - train_start

    sc_laps = pit_stints.report_races(params, stint, races)
    races_of = jax.jit(lambda p, sc: pit_stints.learned_races(config, p, params, sc))
    stats = jax.tree_util.tree_map(np.asarray, races_of(runner.train_state.params, sc_laps))
    learned = stats.t_total.mean(axis=1)
    ref = pit_stints.references(params, stint, sc_laps)
    t = ref["t_total"]
    best = int(np.argmin(learned))
    green = np.asarray(races_of(runner.train_state.params, pit_stints.green_race(stint)).actions)[best, 0]
    curve = np.concatenate(curve)
    within = np.flatnonzero(curve <= 1.01 * t["expectimax_value"])
    report = {
        "layer": "pit", "race": "stints", "seeds": seeds, "races": races, "race_laps": stint.race_laps,
        "learned_per_seed": learned.tolist(),
        "gap_to_expectimax": float(learned.mean() / t["expectimax"] - 1),
        "worst_seed_gap_to_expectimax": float(learned.max() / t["expectimax"] - 1),
        "lead_over_best_fixed_rule": float(1 - learned.mean() / t["best_fixed_rule"]),
        "lead_over_open_loop_plan": float(1 - learned.mean() / t["open_loop_plan"]),
        "spread": float(t["worst_sensible_plan"] / t["expectimax"] - 1),
        "open_loop_plan": ref["open_loop_plan"],
        "best_seed_index": best,
        "learning_curve_t_total": curve.tolist(),
        # the lap-table strategist's report's fields, in the stint race's terms: its optimum (dp_optimal) is
        # the expectimax policy, its best threshold the best fixed rule
        **lap_table_fields(stats, ref, learned, best, green, rewards, within, compile_s, train_s, config),
        "compile_s": compile_s, "train_s": train_s, "devices": devices, "env_steps": config.total_steps * seeds,
        "steps_per_s": config.total_steps * seeds / train_s,
    }
    if out_dir is not None:
        metadata = artifacts.pit_metadata(config.hidden, stint.obs_dim, config, n_actions=stint.num_actions,
                                          preset="stints", seed=seed, seed_index=best, seeds=seeds,
                                          stint_params={f.name: np.asarray(getattr(params, f.name)).tolist()
                                                        for f in dataclasses.fields(params)},
                                          env_race=dict(env_race or {}),
                                          results={k: report[k] for k in ("t_total", "gap_to_expectimax")})
        best_params = jax.tree_util.tree_map(lambda x: np.asarray(x[best]), runner.train_state.params)
        npz, meta = export.save_params(Path(out_dir) / "pit", best_params, metadata, force=force)
        report["out"] = {"params": str(npz), "metadata": str(meta)}
    report["wall_s"] = time.perf_counter() - start
    return report


def lap_table_fields(stats, ref, learned, best, green, rewards, within, compile_s, train_s, config) -> dict:
    """The keys of `jaxrace train pit --json` on the lap table (pipeline.pit.StrategistReport.to_dict) that are
    not the stint report's own; `t_total` gains dp_optimal and best_threshold (aliases) beside its own."""
    t, dnf = ref["t_total"], ref["dnf_rate"]
    return {
        "t_total": {"learned": float(learned.mean()), **t, "dp_optimal": t["expectimax"],
                    "best_threshold": t["best_fixed_rule"]},
        "dnf": {"learned_seeds": int(np.sum(stats.dnf.any(axis=1))), "never_pit": dnf["never_pit"] > 0,
                "best_threshold": dnf["best_fixed_rule"] > 0, "seed_rule": dnf["seed_rule"] > 0},
        "dnf_rate": {"learned": float(stats.dnf.mean()), **dnf},
        "gap_to_dp": float(learned.mean() / t["expectimax"] - 1),
        "learned_stops_per_seed": stats.stops.mean(axis=1).round(3).tolist(),
        "best_threshold_theta": float(ref["best_fixed_rule"].theta),
        "plans": {"dp_optimal": ref["green_race_actions"]["expectimax"], "learned_best_seed": green.tolist(),
                  "best_threshold": ref["green_race_actions"]["best_fixed_rule"]},
        "reward_per_update": np.concatenate(rewards, axis=1).round(5).tolist(),
        # seconds from the start (compile included) until the seed-mean greedy T_total on the trainer's races
        # was within 1 % of the expectimax value, updates taken as evenly spaced over train_s; None if never
        "within_1pct_s": (compile_s + train_s * (within[0] + 1) / config.num_updates) if within.size else None,
    }


def _seed_sharding(devices: int, seeds: int):
    """The runner's leading (seed) axis split over `devices` CPU host devices."""
    from jax.sharding import NamedSharding, PartitionSpec

    from jaxrace.errors import ConfigError
    from jaxrace.learn.pit import env_mesh

    if seeds % devices:
        raise ConfigError(f"{seeds} seeds do not split over {devices} devices")
    try:
        mesh = env_mesh(devices)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return NamedSharding(mesh, PartitionSpec(mesh.axis_names[0]))
