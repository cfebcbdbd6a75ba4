"""Strategy spread on the stint env: how much strategy matters, measured against exact references.

    .venv/bin/python experiments/strategy_spread.py [--races 1000] [--seed 0] [--top 256]

One seeded run of the default StintEnv race on N sampled races (every strategy races the same SC draws):
the expectimax optimum (its DP value and its policy raced), the hindsight bound, the best fixed threshold
rule (with and without searched fill caps), the best open-loop plan, the plan with the SC box, the worst
sensible plan, the spread and the gaps, what the expectimax policy does, and the wall time of each solver.
Prints the report and writes it to experiments/results/strategy_spread.txt.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.sim import stint_references as R
from jaxrace.sim import stints as S

OUT = pathlib.Path(__file__).parent / "results" / "strategy_spread.txt"


def timed(fn):
    start = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - start


def action_name(action: int, config: S.StintConfig) -> str:
    c, f = divmod(int(action) - 1, len(config.fuel_options))
    return f"{S.COMPOUNDS[c]} {config.fuel_options[f]:.3g}"


def rule_text(rule: R.FixedRule, config: S.StintConfig) -> str:
    options = config.fuel_options
    return (f"box when tyre < {float(rule.theta):.2f} (not in the last {int(rule.end_guard)} laps) or fuel short; "
            f"start {S.COMPOUNDS[int(rule.start_compound)]} fill {options[int(rule.start_fill)]:.3g}, "
            f"stop for {S.COMPOUNDS[int(rule.stop_compound)]} fill min({options[int(rule.stop_fill)]:.3g}, cover)")


def behaviour(stats: S.RaceStats, config: S.StintConfig) -> list[str]:
    """What the policy does: stops, compounds and fills, and how it uses safety cars."""
    actions, sc = np.asarray(stats.actions), np.asarray(stats.sc_laps)
    boxed = actions[:, 1:] > 0
    stops = boxed.sum(1)
    lines = ["stops per race: " + ", ".join(f"{k}: {np.mean(stops == k):.0%}" for k in range(stops.max() + 1)
                                          if np.any(stops == k))]
    grid = collections.Counter(action_name(a, config) if a else "medium 1 (default)" for a in actions[:, 0])
    lines.append("start: " + ", ".join(f"{name} {n / len(actions):.0%}" for name, n in grid.most_common()))
    fitted = collections.Counter(action_name(a, config).split()[0] for a in actions[:, 1:][boxed])
    fills = collections.Counter(action_name(a, config).split()[1] for a in actions[:, 1:][boxed])
    lines.append("stops fit: " + ", ".join(f"{c} {n / boxed.sum():.0%}" for c, n in fitted.most_common())
                 + "; fill to: " + ", ".join(f"{f} {n / boxed.sum():.0%}" for f, n in fills.most_common()))
    sequences = collections.Counter()
    for race in actions:
        seq = [action_name(race[0], config).split()[0][0].upper() if race[0] else "M"]
        seq += [action_name(a, config).split()[0][0].upper() for a in race[1:] if a > 0]
        sequences["-".join(seq)] += 1
    races_on = {c: np.mean([any(S.COMPOUNDS[(a - 1) // len(config.fuel_options)] == c if a else c == "medium"
                                for a in [race[0], *race[1:][race[1:] > 0]]) for race in actions])
                for c in S.COMPOUNDS}
    lines.append("races driving each compound: " + ", ".join(f"{c} {v:.0%}" for c, v in races_on.items()))
    lines.append("compound sequences: "
                 + ", ".join(f"{s} {n / len(actions):.0%}" for s, n in sequences.most_common(6)))
    under = boxed & (sc > 0)
    periods = boxed_periods = 0
    for r in range(len(sc)):
        pid = np.cumsum(sc[r] == 1) * (sc[r] > 0)
        for p in range(1, pid.max() + 1):
            periods += 1
            boxed_periods += bool(np.any(under[r] & (pid == p)))
    with_sc = np.any(sc > 0, 1)
    lines.append(f"stops under a SC: {under.sum() / max(boxed.sum(), 1):.0%} of all stops; boxed in "
                 f"{boxed_periods / max(periods, 1):.0%} of {periods} SC periods; "
                 f"races with a SC: {with_sc.mean():.0%}, "
                 f"mean stops with / without a SC: {stops[with_sc].mean():.2f} / "
                 f"{stops[~with_sc].mean() if np.any(~with_sc) else float('nan'):.2f}")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--races", type=int, default=1000, help="sampled races (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the race keys (default 0)")
    parser.add_argument("--top", type=int, default=256, help="open-loop plans re-ranked on the races (default 256)")
    parser.add_argument("--rule-races", type=int, default=200,
                        help="races every fixed rule is scored on before the best 16 are raced on all (default 200)")
    parser.add_argument("--out", type=pathlib.Path, default=OUT, help=f"report file (default {OUT})")
    parser.add_argument("--params", type=pathlib.Path, default=None,
                        help="a fit.json of experiments/stint_fit.py: its fitted race and tank, not the default")
    parser.add_argument("--laps", type=int, default=None, help="race laps (default: the stint race's, 25)")
    args = parser.parse_args(argv)

    config, params = S.StintConfig(), S.default_params()
    race_name = "default StintEnv race"
    if args.params is not None:
        import json

        from jaxrace.race.stint_fit import load_fit

        config, params = load_fit(args.params, config)
        race_name = f"the race fitted in {args.params} ({json.loads(args.params.read_text())['driver']})"
    if args.laps is not None:
        config = dataclasses.replace(config, race_laps=args.laps)
    keys = S.race_keys(args.races, args.seed)
    sc = jax.jit(jax.vmap(lambda k: S.draw_safety_cars(k, params.sc_rate, config)))(keys)

    ex, t_ex = timed(lambda: jax.jit(R.expectimax, static_argnums=1)(params, config))
    dp, t_dp = timed(lambda: S.evaluate_sc(R.table_policy(ex, config), params, config, sc))
    bound, t_hs = timed(lambda: jax.jit(jax.vmap(lambda m: R.hindsight(params, config, m)))(sc > 0))
    (rule, rule_stats, n_rules), t_rule = timed(
        lambda: R.best_fixed_rule(params, config, sc, search_races=args.rule_races))
    (plain, plain_stats, n_plain), t_plain = timed(
        lambda: R.best_fixed_rule(params, config, sc, rules=R.fixed_rule_grid(config, fill_caps=False),
                                  search_races=args.rule_races))
    ol, t_ol = timed(lambda: R.search_open_loop(params, config, sc, top=args.top))
    # what the choices are worth: the optimum on one compound only (the others made 100 s a lap slower, so
    # never used) and with full fills only
    solve = jax.jit(R.expectimax, static_argnums=1)
    v_single = [float(solve(params.replace(pace_s=params.pace_s + 100.0 * (1.0 - jax.nn.one_hot(c, 3))), config).value)
                for c in range(len(S.COMPOUNDS))]
    v_full = float(solve(params, dataclasses.replace(config, fuel_options=(1.0,))).value)

    value = float(ex.value)
    mc, mc_err = float(dp.mean_t_total), float(np.std(dp.t_total) / np.sqrt(args.races))

    def mean(x):
        return float(jnp.mean(x))

    def gap(x):
        return 100 * (mean(x) - value) / value

    spread = mean(ol.worst_t) - mean(ol.best_t)
    spread_pct = 100 * spread / mean(ol.best_t)
    gaps = {"best fixed rule": gap(rule_stats.t_total), "best fixed rule, plain fills": gap(plain_stats.t_total),
            "best open-loop plan": gap(ol.best_t), "open-loop + SC box": gap(ol.sc_best_t)}
    b_ok = min(gaps["best fixed rule"], gaps["best open-loop plan"]) >= 1.5
    p = params
    sc_np = np.asarray(sc)
    with_sc = np.any(sc_np > 0, 1)
    typical = float(p.lane_loss_s + p.tyre_change_s + p.refuel_s * 2 / 3)  # a green stop adding 2/3 of a tank
    lines = [
        f"strategy_spread: {args.races} sampled races (seed {args.seed}), {race_name}",
        f"race: {config.race_laps} laps, tank {config.tank_laps} laps, fill options "
        + "/".join(f"{x:.3g}" for x in config.fuel_options)
        + f"; SC {config.sc_length[0]}-{config.sc_length[1]} laps, starting on {float(p.sc_rate):.3g} of the "
        f"eligible green laps: {with_sc.mean():.0%} of the races see one, {np.sum(sc_np == 1) / args.races:.2f} "
        f"SC periods a race, {np.mean(sc_np > 0):.1%} of the laps",
        "compounds (soft, medium, hard): pace +" + "/".join(f"{x:.2f}" for x in np.asarray(p.pace_s)) + " s, wear "
        + "/".join(f"{x:.3f}" for x in np.asarray(p.wear_per_lap)) + f" per lap (x (1 + {float(p.wear_fuel):.2f} * "
        "tanks aboard)), deg " + "/".join(f"{x:.2f}" for x in np.asarray(p.deg_s)) + " s per unit wear, cliff below "
        + "/".join(f"{x:.2f}" for x in np.asarray(p.cliff)) + f" (+{float(p.cliff_s):.1f} s at 0)",
        f"base lap {float(p.base_lap_s):.1f} s, fuel {float(p.fuel_mass_s):.1f} s/lap per tank; a stop: lane "
        f"{float(p.lane_loss_s):.1f} s + refuel {float(p.refuel_s):.1f} s/tank + tyres {float(p.tyre_change_s):.1f} s "
        f"(adding 2/3 of a tank: {typical:.1f} s green, {float(p.sc_stop_share) * typical:.1f} s under a SC: "
        f"share {float(p.sc_stop_share):.2f}); SC lap {float(p.sc_lap_s):.1f} s",
        "",
        f"expectimax        DP value {value:8.2f} s | raced {mc:8.2f} +- {mc_err:.2f} s, DNF {float(dp.dnf_rate):.1%}",
        f"hindsight bound   mean     {mean(bound):8.2f} s "
        f"({100 * (value - mean(bound)) / value:.2f} % below expectimax)",
        f"best fixed rule   mean     {mean(rule_stats.t_total):8.2f} s, DNF {float(rule_stats.dnf_rate):.1%}: "
        + rule_text(rule, config),
        f"  plain fills     mean     {mean(plain_stats.t_total):8.2f} s: " + rule_text(plain, config),
        f"best open-loop    mean     {mean(ol.best_t):8.2f} s: {R.describe_plan(ol.best, config)}",
        f"open-loop + SC    mean     {mean(ol.sc_best_t):8.2f} s (window {ol.sc_window} laps): "
        f"{R.describe_plan(ol.sc_best, config)}",
        f"worst sensible    mean     {mean(ol.worst_t):8.2f} s: {R.describe_plan(ol.worst, config)}",
        "",
        f"(a) spread worst sensible - best open-loop: {spread:.1f} s = {spread_pct:.2f} % of race time "
        f"(target >= 5 %: {'met' if spread_pct >= 5 else 'NOT met'})",
        "(b) gaps to the expectimax value: " + ", ".join(f"{k} {v:+.2f} %" for k, v in gaps.items())
        + f" (target >= 1.5 % for the rule and the plan: {'met' if b_ok else 'NOT met'})",
        f"    a strategist 0.5 % behind expectimax would lead the best rule by "
        f"{gaps['best fixed rule'] - 0.5:+.2f} % and the best plan by {gaps['best open-loop plan'] - 0.5:+.2f} %",
        f"(c) hindsight bound {mean(bound):.2f} s: the value of knowing the SCs in advance is "
        f"{value - mean(bound):.1f} s",
        "choices (expected race time lost): one compound only: "
        + ", ".join(f"{name} {v - value:+.1f} s" for name, v in zip(S.COMPOUNDS, v_single))
        + f"; full fills only {v_full - value:+.1f} s",
        "",
        f"expectimax policy: grid {action_name(int(ex.grid_action), config) if int(ex.grid_action) else 'medium 1'}",
        *("  " + line for line in behaviour(dp, config)),
        "",
        f"searched: fixed rules {n_rules} (theta 0-0.6 step 0.05 x end guard 0/2/4 x start compound x start fill x "
        f"stop compound x stop-fill cap; plain fills: start full, no cap, {n_plain}), each scored on the first "
        f"{min(args.rule_races, args.races)} races, the best 16 raced on all",
        f"          open-loop plans {ol.searched} (0-{R.MAX_STOPS} stops at any laps, any compound per stint, each "
        f"stint filled to the smallest option covering its green laps), ranked with no SC; the best {args.top} raced "
        f"on all races "
        f"(+ SC box, windows 1-4 laps); worst sensible: 1-{R.MAX_STOPS} stops, <= 1 lap below the cliff, "
        f"stints >= 3 laps, among the {args.top} slowest such with no SC",
        f"wall time (s): expectimax {t_ex:.1f}, its races {t_dp:.1f}, hindsight {t_hs:.1f} ({args.races} races), "
        f"fixed rules {t_rule:.1f} + plain {t_plain:.1f}, open-loop search {t_ol:.1f} (includes compiles)",
    ]
    report = "\n".join(lines)
    print(report)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
