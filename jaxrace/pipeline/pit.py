"""A strategist training run: `seeds` strategists trained at once (vmapped), raced against the exact DP optimum
and the fixed rules on the lap table, the best seed exported as OUT/pit.npz + .json."""

from __future__ import annotations

import dataclasses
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

REFERENCES = ("dp_optimal", "best_threshold", "never_pit", "seed_rule")  # what pit_train.compare races


@dataclasses.dataclass(frozen=True)
class StrategyRace:
    """One strategy on the evaluation race (lap 0, full): T_total (with the DNF penalty if it ran dry), its
    stops and the decision of every lap (1 = box)."""

    t_total: float
    dnf: bool
    stops: int
    plan: tuple[int, ...]

    @classmethod
    def of(cls, result) -> StrategyRace:
        """From a strategy.RaceResult or a DPResult (numpy leaves)."""
        plan = getattr(result, "actions", None)
        plan = result.plan if plan is None else plan
        return cls(float(result.t_total), bool(getattr(result, "dnf", False)), int(result.stops),
                   tuple(int(a) for a in plan))


@dataclasses.dataclass(frozen=True)
class StrategistReport:
    """`seeds` learned strategists beside the references on one lap table, and how the training went.
    `about`: what was trained (preset, reward, lap table, exports ...); `to_dict()` is pit.json's report."""

    seeds: int
    learned: tuple[StrategyRace, ...]  # one per seed
    references: dict  # name (REFERENCES) -> StrategyRace
    best_threshold_theta: float
    learning_curve_t_total: tuple[float, ...]  # seed-mean greedy T_total after every update
    reward_per_update: list  # (seeds, updates): mean reward per decision (the paper's Fig. 3-4)
    within_1pct_s: float | None
    compile_s: float
    train_s: float
    wall_s: float
    env_steps: int
    about: dict = dataclasses.field(default_factory=dict)

    @property
    def learned_mean(self) -> float:
        return float(np.mean([r.t_total for r in self.learned]))

    @property
    def gap_to_dp(self) -> float:
        return self.learned_mean / self.references["dp_optimal"].t_total - 1.0

    @property
    def best_seed_index(self) -> int:
        return int(np.argmin([r.t_total for r in self.learned]))

    @property
    def steps_per_s(self) -> float:
        return self.env_steps / self.train_s

    def with_about(self, **about) -> StrategistReport:
        return dataclasses.replace(self, about={**self.about, **about})

    def to_dict(self) -> dict:
        ref = self.references
        best = self.best_seed_index
        return {
            "seeds": self.seeds,
            "t_total": {"learned": self.learned_mean, **{name: ref[name].t_total for name in REFERENCES}},
            "dnf": {"learned_seeds": sum(r.dnf for r in self.learned), "never_pit": ref["never_pit"].dnf,
                    "best_threshold": ref["best_threshold"].dnf, "seed_rule": ref["seed_rule"].dnf},
            "gap_to_dp": self.gap_to_dp,
            "learned_per_seed": [r.t_total for r in self.learned],
            "learned_stops_per_seed": [r.stops for r in self.learned],
            "best_seed_index": best,
            "best_threshold_theta": self.best_threshold_theta,
            "plans": {"dp_optimal": list(ref["dp_optimal"].plan), "learned_best_seed": list(self.learned[best].plan),
                      "best_threshold": list(ref["best_threshold"].plan)},
            "learning_curve_t_total": list(self.learning_curve_t_total),
            "reward_per_update": self.reward_per_update,
            "within_1pct_s": self.within_1pct_s,
            "compile_s": self.compile_s,
            "train_s": self.train_s,
            "wall_s": self.wall_s,
            "env_steps": self.env_steps,
            "steps_per_s": self.steps_per_s,
            "lap_table": "given",
            **self.about,
        }


def _chunk_size(num_updates: int, chunks: int = 10) -> int:
    """The divisor of num_updates nearest num_updates / chunks: equal chunks compile once."""
    target = max(1, num_updates / chunks)
    divisors = [d for d in range(1, num_updates + 1) if num_updates % d == 0]
    return min(divisors, key=lambda d: (abs(math.log(d / target)), d))


def train_pit(out_dir: Path, config, *, table_spec: str, seeds: int, seed: int, preset: str, reward: str,
              force: bool, callbacks=(), figures=None) -> StrategistReport:
    """Train `seeds` strategists, export the best as OUT/pit.npz + pit.json, and return the report."""
    table, table_name = artifacts.load_table(table_spec)
    report, params = train_and_compare(config, seeds=seeds, seed=seed, table=table, callbacks=callbacks)
    report = report.with_about(lap_table=table_name, layer="pit", preset=preset, reward=reward)
    best = report.best_seed_index
    summary = report.to_dict()
    metadata = artifacts.pit_metadata(
        config.hidden, config.env.obs_dim, config, preset=preset,
        seed=seed,  # the exported run's key: jax.random.split(PRNGKey(seed), seeds)[seed_index]
        seed_index=best, seeds=seeds, results={k: summary[k] for k in ("t_total", "gap_to_dp", "learned_per_seed")},
        lap_table=table_name)
    best_params = jax.tree_util.tree_map(lambda x: np.asarray(x[best]), params)
    npz, meta = export.save_params(Path(out_dir) / "pit", best_params, metadata, force=force)
    out = {"params": str(npz), "metadata": str(meta)}
    if figures is not None:
        figures.reward_curves(Path(out_dir) / "reward_curves.png", report.reward_per_update)
        out["reward_curves"] = str(Path(out_dir) / "reward_curves.png")
    return report.with_about(out=out)


def train_and_compare(config, seeds: int = 8, seed: int = 0, table=None,
                      callbacks=()) -> tuple[StrategistReport, object]:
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
    learned = races["learned"]
    curve = np.concatenate(greedy, axis=1).mean(axis=0)
    dp_t = float(races["dp_optimal"].t_total)
    within = np.flatnonzero(curve <= 1.01 * dp_t)
    report = StrategistReport(
        seeds=seeds,
        learned=tuple(StrategyRace(float(learned.t_total[k]), bool(learned.dnf[k]), int(learned.stops[k]),
                                   tuple(int(a) for a in learned.actions[k])) for k in range(seeds)),
        references={name: StrategyRace.of(races[name]) for name in REFERENCES},
        best_threshold_theta=float(races["best_threshold_theta"]),
        learning_curve_t_total=tuple(float(t) for t in curve),
        reward_per_update=np.concatenate(rewards, axis=1).round(5).tolist(),
        # seconds from the start (compile included) until the seed-mean greedy T_total was within 1% of
        # DP, taking updates as evenly spaced over train_s; None if it never was
        within_1pct_s=(compile_s + train_s * (within[0] + 1) / config.num_updates) if within.size else None,
        compile_s=compile_s, train_s=train_s, wall_s=time.perf_counter() - start,
        env_steps=config.total_steps * seeds,
    )
    return report, params
