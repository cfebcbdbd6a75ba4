"""Race reports: the hierarchical agent beside its baselines, on the same held-out tracks, in one run.

The entries of a report: the learned driver with the learned strategist (the hierarchical agent), with the
DP-optimal plan and the best fixed threshold of its lap table, with never pitting, with a sweep of fixed
thresholds; and the scripted expert with the best threshold of its own table. Each entry races every track
of the report; T_total = T_drive + sum(T_pit) in simulated seconds. Entries are ranked by races not
finished (fewer first), then mean T_total over the races they finished; comparisons between two entries are
paired, over the tracks both finished.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.learn.artifacts import load_driver, saved_track_config
from jaxrace.learn.networks import PitMLP
from jaxrace.race import evaluate, hierarchy
from jaxrace.race.hierarchy import PitStrategy
from jaxrace.sim import render, strategy
from jaxrace.sim.env import EnvConfig, RaceEnv

HIERARCHICAL = "learned driver + learned strategist"
DP_TRACK = "learned driver + DP plan for the track"
TRACE_SECONDS = 0.8  # simulated seconds between the samples of fuel, tire, speed kept for the plots
DEFAULT_THRESHOLDS = tuple(round(0.1 + 0.05 * i, 2) for i in range(9))  # 0.10 ... 0.50


@dataclasses.dataclass(frozen=True)
class Entry:
    name: str
    driver: str  # "learned" or "expert"
    strategy: PitStrategy  # one strategist (no leading axes)
    note: str = ""
    sweep: bool = False  # part of the fixed-threshold sweep (ranked, not printed lap by lap)
    per_track: bool = False  # the plan is the DP optimum of the table scaled to each track's length


def lineup(laps: int, driver_table: strategy.LapTable, expert_table: strategy.LapTable, *, learned_pit: bool,
           thresholds=DEFAULT_THRESHOLDS, reward_mode: str = "race_time", track_dp: bool = False) -> list[Entry]:
    """The entries of a report. The DP plan and the best threshold are those of the lap table of the driver
    that races them: what a strategist planning on that table would do. track_dp adds the DP plan of the
    table scaled to each track's length (lap time, fuel and wear per lap grow with it): an oracle that knows
    the track before the start."""
    config = strategy.StrategyConfig(race_laps=laps, reward_mode="race_time")
    dp = jax.jit(strategy.dp_optimum, static_argnums=1)(driver_table, config)
    best = jax.jit(lambda table: strategy.best_threshold(table, config)[0])
    theta, expert_theta = best(driver_table), best(expert_table)
    plan = [int(a) for a in np.asarray(dp.plan)]
    entries = []
    if learned_pit:
        label = "Eq. 5 reward" if reward_mode != "race_time" else "PPO on the lap table"
        entries.append(Entry(HIERARCHICAL, "learned", PitStrategy.learned(laps), label))
    entries += [
        Entry("learned driver + DP-optimal plan", "learned", PitStrategy.fixed_plan(dp.plan),
              f"box on laps {[k + 1 for k, a in enumerate(plan) if a] or 'none'}"),
        Entry("learned driver + best threshold", "learned", PitStrategy.threshold(theta, laps),
              f"theta = {float(theta):.3f}"),
        *([Entry(DP_TRACK, "learned", PitStrategy.never(laps), "table scaled to the track's length",
                 per_track=True)] if track_dp else []),
        Entry("learned driver + never pit", "learned", PitStrategy.never(laps)),
        Entry("expert driver + best threshold", "expert", PitStrategy.threshold(expert_theta, laps),
              f"theta = {float(expert_theta):.3f} (expert's table)"),
    ]
    entries += [Entry(f"learned driver + threshold {t:.2f}", "learned", PitStrategy.threshold(t, laps),
                      f"theta = {t:.2f}", sweep=True) for t in thresholds]
    return entries


def race_env(track_cfg, frame_size: int, view_metres: float, mode: str, cars: int = 1) -> RaceEnv:
    return RaceEnv(EnvConfig(num_cars=cars, track=track_cfg, frame_size=frame_size, view_metres=view_metres,
                             resource_mode=mode))


def held_out_pool(seeds, track_cfg):
    return jax.jit(jax.vmap(lambda s: evaluate.held_out_track(s, track_cfg)))(jnp.asarray(seeds))


def max_decisions_for(laps: int, table: strategy.LapTable, dt: float, repeat: int) -> int:
    """Twice the table's slowest lap for every lap: a clean but slow race is never cut off."""
    return int(math.ceil(laps * 2.0 * float(jnp.max(table.lap_time)) / (dt * repeat)))


def race_entries(entries: list[Entry], seeds, *, track_cfg, mode: str, laps: int, actor=None, actor_params=None,
                 driver_env: dict | None = None, pit_net: PitMLP | None = None, pit_params=None,
                 pit_obs_dim: int = 3, driver_table: strategy.LapTable, expert_table: strategy.LapTable,
                 table_length_m: float | None = None) -> dict:
    """RaceLogs (numpy, leading axes (tracks, entries, ...)) for each driver kind: {"learned": ..., "expert": ...},
    entries in the order given within each kind. table_length_m: the mean lap length the driver's table was
    measured on (for per_track entries)."""
    pool = held_out_pool(seeds, track_cfg)
    ids = jnp.arange(len(seeds))
    if any(e.per_track for e in entries) and table_length_m is None:
        raise ValueError("a per-track DP entry needs the table's lap length (table_length_m)")
    config = strategy.StrategyConfig(race_laps=laps)

    @jax.jit
    def track_plans(table):
        scales = pool.length / table_length_m
        return jax.vmap(lambda k: strategy.dp_optimum(strategy.scaled_table(table, k), config).plan)(scales)
    out = {}
    for kind in hierarchy.DRIVERS:
        group = [e for e in entries if e.driver == kind]
        if not group:
            continue
        # one strategist per (track, entry): most are the same on every track, per-track DP plans are not
        strategies = hierarchy.stack([e.strategy for e in group])
        strategies = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (len(seeds),) + x.shape), strategies)
        for j, e in enumerate(group):
            if e.per_track:
                plans = track_plans(driver_table if kind == "learned" else expert_table).astype(bool)
                strategies = strategies.replace(plan=strategies.plan.at[:, j].set(plans))
        if kind == "learned":
            env = race_env(track_cfg, driver_env["frame_size"], driver_env["view_metres"], mode)
            repeat, table = driver_env["action_repeat"], driver_table
        else:  # the expert drives at its calibrated rate, a decision every physics step, and needs no frames
            env, repeat, table = race_env(track_cfg, 0, 48.0, mode), 1, expert_table
        params = env.default_params()
        if env.config.frame_size:
            maps = jax.jit(render.build_textures, static_argnums=(1, 2))(pool, track_cfg, env.config.render_config)
            params = params.replace(textures=maps)
        race = hierarchy.make_race(
            env, (kind,), laps=laps, repeat=repeat, actor=actor if kind == "learned" else None,
            pit_net=pit_net, pit_obs_dim=pit_obs_dim,
            max_decisions=max_decisions_for(laps, table, float(params.race.dt), repeat),
            trace_every=max(1, round(TRACE_SECONDS / (float(params.race.dt) * repeat))),
        )

        def one(i, strat, params, actor_params, pit_params, race=race):
            track = jax.tree_util.tree_map(lambda x: x[i], pool)
            car_axis = jax.tree_util.tree_map(lambda x: x[None], strat)
            return race(track, params, car_axis, actor_params, pit_params, i)

        program = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, 0, None, None, None)),
                                   in_axes=(0, 0, None, None, None)))
        logs = program(ids, strategies, params, actor_params if kind == "learned" else None, pit_params)
        out[kind] = jax.tree_util.tree_map(np.asarray, logs)
    return out


# ---------------------------------------------------------------------------------------------- summaries
_T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042]


def mean_ci95(values) -> tuple[float | None, float | None]:
    """Mean and the half-width of its 95% confidence interval (Student t); None where undefined."""
    x = np.asarray([v for v in values if v is not None], np.float64)
    if x.size == 0:
        return None, None
    if x.size == 1:
        return float(x[0]), None
    t = _T975[x.size - 2] if x.size - 1 <= len(_T975) else 1.96
    return float(x.mean()), float(t * x.std(ddof=1) / math.sqrt(x.size))


def outcome(log, t: int, e: int) -> str:
    if log.finished[t, e, 0]:
        return "finished"
    if log.stalled[t, e, 0]:
        return "ran dry"
    if log.crashed[t, e, 0]:
        return "crashed"
    return "timed out"


def race_record(log, t: int, e: int, laps: int) -> dict:
    """One race of car 0 as plain numbers: the paper's Table 1 rows and the totals."""
    done = int(log.laps_done[t, e, 0])
    rows = [{"lap": k + 1, "lap_time_s": round(float(log.lap_time[t, e, 0, k]), 3),
             "fuel": round(float(log.fuel_at_line[t, e, 0, k]), 4),
             "tire": round(float(log.tire_at_line[t, e, 0, k]), 4),
             "pit": bool(log.pitted[t, e, 0, k]), "box_called": bool(log.box_called[t, e, 0, k])}
            for k in range(min(done, laps))]
    finished = bool(log.finished[t, e, 0])
    total = float(log.race_time[t, e, 0])
    pit = float(log.pit_time[t, e, 0])
    return {
        "outcome": outcome(log, t, e),
        "t_total_s": round(total, 3) if finished else None,
        "t_drive_s": round(total - pit, 3) if finished else None,
        "t_pit_s": round(pit, 3),
        "stops": int(log.stops[t, e, 0]),
        "laps_done": done,
        "race_time_s": round(total, 3),
        "laps": rows,
    }


def trace_record(log, t: int, e: int) -> dict:
    n = int(log.trace["chunks"][t, e])
    def values(x):
        x = np.asarray(x[t, e, :n, 0])
        return x.tolist() if x.dtype == bool else x.round(4).tolist()

    return {k: values(v) for k, v in log.trace.items() if k != "chunks"}


def summarise(entries: list[Entry], logs: dict, seeds, laps: int, *, with_trace: bool = False) -> dict:
    """The report as plain data: per entry its races, aggregates, rank; and the issue's targets."""
    rows = []
    position = {kind: 0 for kind in logs}
    for entry in entries:
        log, e = logs[entry.driver], position[entry.driver]
        position[entry.driver] += 1
        races = []
        for t, seed in enumerate(seeds):
            record = {"seed": int(seed), **race_record(log, t, e, laps)}
            if with_trace and not entry.sweep and t == 0:  # the plots draw the main entries on the first track
                record["trace"] = trace_record(log, t, e)
            races.append(record)
        totals = [r["t_total_s"] for r in races]
        mean, ci = mean_ci95(totals)
        rows.append({
            "name": entry.name, "driver": entry.driver, "note": entry.note, "sweep": entry.sweep,
            "finished": sum(t is not None for t in totals), "dnf": sum(t is None for t in totals),
            "t_total_mean_s": mean, "t_total_ci95_s": ci,
            "stops_mean": float(np.mean([r["stops"] for r in races])),
            "races": races,
        })
    ranked = sorted(range(len(rows)), key=lambda i: (rows[i]["dnf"], rows[i]["t_total_mean_s"] or math.inf))
    for rank, i in enumerate(ranked, 1):
        rows[i]["rank"] = rank
    report = {"seeds": [int(s) for s in seeds], "laps": laps, "entries": rows,
              "ranking": [rows[i]["name"] for i in ranked]}
    if rows and rows[0]["name"] == HIERARCHICAL:
        report["vs_hierarchical"] = {r["name"]: paired(rows[0], r) for r in rows[1:]}
        report["targets"] = targets(rows, report["vs_hierarchical"])
    return report


def paired(a: dict, b: dict) -> dict:
    """b against a on the tracks both finished: mean difference of T_total (b - a), and as % of a."""
    both = [(x["t_total_s"], y["t_total_s"]) for x, y in zip(a["races"], b["races"])
            if x["t_total_s"] is not None and y["t_total_s"] is not None]
    if not both:
        return {"tracks": 0, "mean_diff_s": None, "pct": None, "dnf_a": a["dnf"], "dnf_b": b["dnf"]}
    diff = [y - x for x, y in both]
    mean_a = float(np.mean([x for x, _ in both]))
    mean, ci = mean_ci95(diff)
    return {"tracks": len(both), "mean_diff_s": mean, "ci95_s": ci, "pct": 100.0 * mean / mean_a,
            "dnf_a": a["dnf"], "dnf_b": b["dnf"]}


def targets(rows: list[dict], vs: dict) -> dict:
    """The issue's targets: within 2 % of learned driver + DP plan; ahead of every fixed threshold (paired mean
    ahead, and no more races lost)."""
    dp = vs.get("learned driver + DP-optimal plan", {})
    # T_total of the hierarchical agent relative to DP: minus the paired difference (DP - hierarchical)
    gap = None if dp.get("pct") is None else -dp["pct"]
    thresholds = {name: v for name, v in vs.items() if "threshold" in name and name.startswith("learned driver")}
    ahead = {name: (v["dnf_a"] <= v["dnf_b"]) and (v["mean_diff_s"] is None or v["mean_diff_s"] >= 0)
             for name, v in thresholds.items()}
    track_dp = vs.get(DP_TRACK, {})
    return {"gap_to_dp_pct": gap, "within_2pct_of_dp": gap is not None and gap <= 2.0,
            "gap_to_track_dp_pct": None if track_dp.get("pct") is None else -track_dp["pct"],
            "ahead_of_every_threshold": all(ahead.values()) if ahead else None, "ahead_of": ahead}


# ------------------------------------------------------------------------------------------------- text
def lap_table_text(name: str, race: dict) -> str:
    """The paper's Table 1 for one race."""
    lines = [f"{name}  [track {race['seed']}]",
             "  lap   lap time    fuel    tire   pit"]
    for r in race["laps"]:
        pit = "yes" if r["pit"] else "no"
        lines.append(f"  {r['lap']:>3}   {r['lap_time_s']:7.2f} s  {100 * r['fuel']:5.1f}%  "
                     f"{100 * r['tire']:5.1f}%   {pit}")
    if race["t_total_s"] is not None:
        lines.append(f"  T_total {race['t_total_s']:.2f} s = T_drive {race['t_drive_s']:.2f} s + T_pit "
                     f"{race['t_pit_s']:.2f} s ({race['stops']} stops)")
    else:
        lines.append(f"  DNF: {race['outcome']} after {race['laps_done']} laps ({race['race_time_s']:.1f} s)")
    return "\n".join(lines)


def ranking_text(report: dict) -> str:
    n = len(report["seeds"])
    many = n > 1
    head = f"ranking on {n} track{'s' if many else ''} x {report['laps']} laps (T_total, simulated s)"
    lines = [head, f"  {'#':>2}  {'entry':<40} {'finished':>8}  {'T_total':>18}  {'stops':>5}  {'vs hierarchical':>16}"]
    vs = report.get("vs_hierarchical", {})
    for name in report["ranking"]:
        row = next(r for r in report["entries"] if r["name"] == name)
        mean, ci = row["t_total_mean_s"], row["t_total_ci95_s"]
        if mean is None:
            total = "DNF"
        else:
            total = f"{mean:8.2f} +- {ci:5.2f}" if (many and ci is not None) else f"{mean:8.2f}"
        delta = vs.get(name, {})
        d = "" if not delta or delta.get("mean_diff_s") is None else f"{delta['mean_diff_s']:+8.2f} s"
        lines.append(f"  {row['rank']:>2}  {name:<40} {row['finished']:>4}/{n:<3}  {total:>18}  "
                     f"{row['stops_mean']:5.2f}  {d:>16}")
    t = report.get("targets")
    if t:
        gap = "n/a" if t["gap_to_dp_pct"] is None else f"{t['gap_to_dp_pct']:+.2f} %"
        if t.get("gap_to_track_dp_pct") is not None:
            lines.append(f"  hierarchical vs learned driver + DP plan for the track: {t['gap_to_track_dp_pct']:+.2f} %")
        lines.append(f"  hierarchical vs learned driver + DP plan: {gap} (target <= +2 %: "
                     f"{'met' if t['within_2pct_of_dp'] else 'not met'}); beaten by no fixed threshold: "
                     f"{'yes' if t['ahead_of_every_threshold'] else 'no'}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- grid race
def grid_lineup(cars: int, laps: int, driver_table, expert_table) -> list[Entry]:
    """Grid order: the hierarchical agent on pole, then the expert, then the learned driver's baselines."""
    main = {e.name: e for e in lineup(laps, driver_table, expert_table, learned_pit=True, thresholds=())}
    order = (HIERARCHICAL, "expert driver + best threshold", "learned driver + DP-optimal plan",
             "learned driver + best threshold")
    return [main[name] for name in order[:cars]]


def race_grid(seed: int, laps: int, cars: int, *, track_cfg, mode: str, actor, actor_params, driver_env: dict,
              pit_net, pit_params, driver_table, expert_table, pit_obs_dim: int = 3) -> dict:
    """One race of `cars` cars on one track from a grid, with contact. Every car decides at the learned
    driver's rate (its action repeat), the expert included."""
    entries = grid_lineup(cars, laps, driver_table, expert_table)
    env = race_env(track_cfg, driver_env["frame_size"], driver_env["view_metres"], mode, cars=cars)
    params = env.default_params()
    repeat = driver_env["action_repeat"]
    race = hierarchy.make_race(
        env, tuple(e.driver for e in entries), laps=laps, repeat=repeat, actor=actor, pit_net=pit_net,
        pit_obs_dim=pit_obs_dim, max_decisions=max_decisions_for(laps, driver_table, float(params.race.dt), repeat),
        trace_every=max(1, round(TRACE_SECONDS / (float(params.race.dt) * repeat))),
    )
    track = jax.jit(evaluate.held_out_track, static_argnums=1)(seed, track_cfg)
    strategies = hierarchy.stack([e.strategy for e in entries])
    log = jax.tree_util.tree_map(np.asarray, jax.jit(race)(track, params, strategies, actor_params, pit_params))
    finish = [float(log.race_time[c]) if log.finished[c] else None for c in range(cars)]
    winner = min((t for t in finish if t is not None), default=None)
    rows = []
    for c, entry in enumerate(entries):
        one = car_view(log, c)
        record = race_record(one, 0, 0, laps)
        record["trace"] = trace_record(one, 0, 0)
        rows.append({"car": c, "name": entry.name, "note": entry.note, "driver": entry.driver,
                     "position": int(log.position[c]), "gap_s": None if finish[c] is None or winner is None
                     else round(finish[c] - winner, 3), **record})
    return {"seed": seed, "laps": laps, "cars": cars, "entries": sorted(rows, key=lambda r: r["position"])}


def car_view(log: hierarchy.RaceLog, c: int) -> hierarchy.RaceLog:
    """Car c of one race, shaped as (1 track, 1 entry, 1 car, ...) like the logs race_record reads."""
    per_car = {f.name: getattr(log, f.name)[c][None, None, None] for f in dataclasses.fields(log)
               if f.name not in ("decisions", "trace", "snapshots")}
    trace = {k: v[:, c][None, None, :, None] for k, v in log.trace.items() if k != "chunks"}
    trace["chunks"] = np.asarray(log.trace["chunks"])[None, None]
    return log.replace(**per_car, trace=trace)


def grid_text(grid: dict) -> str:
    lines = [f"grid race: {grid['cars']} cars, {grid['laps']} laps, track {grid['seed']} (contact on)", "",
             f"  {'pos':>3}  {'car':>3}  {'entry':<40} {'T_total':>9}  {'gap':>8}  {'stops':>5}  outcome"]
    for r in grid["entries"]:
        total = "DNF" if r["t_total_s"] is None else f"{r['t_total_s']:.2f}"
        gap = "" if r["gap_s"] is None else ("leader" if r["gap_s"] == 0 else f"+{r['gap_s']:.2f}")
        lines.append(f"  {r['position']:>3}  {r['car']:>3}  {r['name']:<40} {total:>9}  {gap:>8}  {r['stops']:>5}  "
                     f"{r['outcome']} ({r['laps_done']} laps)")
    lines.append("")
    for r in grid["entries"]:
        lines += [lap_table_text(f"car {r['car']}: {r['name']}", {**r, "seed": grid["seed"]}), ""]
    return "\n".join(lines).rstrip()


# ------------------------------------------------------------------------------------- driver validation
VALIDATION_LAPS = 10


def race_plan(driver_stem, seeds, laps: int = VALIDATION_LAPS, table: strategy.LapTable | None = None) -> dict:
    """A driver export raced over `laps` laps with the DP plan of a lap table (default: the packaged expert
    table: one stop) on each track: what picking a driver for the hierarchical race should look at."""
    table = strategy.default_lap_table() if table is None else table
    actor, actor_params, meta = load_driver(driver_stem)
    plan = strategy.dp_optimum(table, strategy.StrategyConfig(race_laps=laps)).plan
    entries = [Entry("plan", "learned", PitStrategy.fixed_plan(plan))]
    logs = race_entries(entries, seeds, track_cfg=saved_track_config(meta), mode="physical", laps=laps,
                        actor=actor, actor_params=actor_params, driver_env=meta["env"], driver_table=table,
                        expert_table=table)
    races = summarise(entries, logs, seeds, laps)["entries"][0]
    return {"finished": races["finished"], "t_total_s": [r["t_total_s"] for r in races["races"]],
            "plan": [int(a) for a in np.asarray(plan)]}
