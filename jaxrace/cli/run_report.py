"""The Markdown report of a `jaxrace train all` run (OUT/report.md), rendered from the run's report dict."""

from __future__ import annotations


def run_report_markdown(report: dict) -> str:
    """The report.md of a `train all` run: its report dict (pipeline.train_all) as Markdown."""
    d, p = report["driver"], report["pit"]
    t = p["t_total"]

    def fmt(x, spec=".2f"):
        return "n/a" if x is None else format(x, spec)

    def race_line(name, race):
        if not race:
            return f"- {name}: not raced"
        return (f"- {name}: laps completed {100 * race['completion_rate']:.1f} % ({race['crashes']} crashes in "
                f"{race['tracks']} races of {race['laps_per_race']} laps), mean flying lap "
                f"{fmt(race['mean_lap_time_s'])} s, limit {fmt(race['limit_lap_time_s'])} s, "
                f"ratio {fmt(race['lap_time_ratio'], '.3f')}")

    seeds = (d.get("race") or {}).get("seeds")
    chosen = (d.get("selection") or {}).get("chosen", "driver")
    lines = [
        "# jaxrace run report",
        "",
        "## Driver (CNN-LSTM from pixels)",
        f"- {d['updates']} updates, {d['decisions']:,} decisions (action repeat {d['action_repeat']}), "
        f"{fmt(d['decisions_per_s'], ',.0f')} decisions/s, compile {d['compile_s']:.1f} s, "
        f"train {d['train_s']:.0f} s",
        f"- held-out track seeds {seeds}, greedy policy:",
    ]
    if d.get("selection"):
        lines += [
            race_line(f"driver.npz (= {chosen}, chosen on validation tracks)", d.get("race")),
            race_line("candidate: after imitation (DAgger) only", d.get("race_driver_imitation")),
            race_line("candidate: imitation, then PPO", d.get("race_driver_ppo")),
        ]
    else:
        lines.append(race_line("driver.npz", d.get("race")))
    lines += [
        "",
        "## Strategist (PPO MLP), 10-lap race on the lap table " + report["lap_table"],
        f"- T_total learned {t['learned']:.2f} s | DP optimum {t['dp_optimal']:.2f} s | best threshold "
        f"{t['best_threshold']:.2f} s | never pit {t['never_pit']:.2f} s",
        f"- gap to DP {100 * p['gap_to_dp']:.3f} %, DP plan (1 = box) {p['plans']['dp_optimal']}",
        "",
        "Training curves: `curve.png` (driver), `reward_curves.png` (reward per update and cumulative, both layers).",
        "",
    ]
    stages = report.get("stage_wall_s")
    if stages:
        lines += ["Wall time by stage: " + ", ".join(f"{name} {seconds / 60:.1f} min" for name, seconds in
                                                     stages.items()) + f" (total {sum(stages.values()) / 60:.1f} min)",
                  ""]
    joint = report.get("joint")
    if joint:
        lines += ["## Both layers trained together (`joint/`), warm-started from the two above",
                  f"- {joint['updates']} updates, {fmt(joint['decisions_per_s'], ',.0f')} decisions/s, "
                  f"{joint['strategist_calls']:.0f} strategist calls, {joint['pit_stops']:.0f} stops, "
                  f"{joint['dnfs']:.0f} DNFs in training", ""]
    race = report.get("race")
    if race:
        who = "the joint pair, beside the pair trained apart (versus)" if joint else "the run's driver and strategist"
        lines += [f"## Both layers racing: 10-lap race in the full environment (`race/`), {who}", "",
                  race["text"].split("\n", 2)[-1].strip(), "",
                  "Plots: `race/race_lap_times.png`, `race/race_resources.png`; GIF: `race/pit_lap.gif`.", ""]
    stints = report.get("stints")
    if stints and stints.get("skipped"):
        lines += ["## The stint race (`stints/`)", f"- not raced: {stints['skipped']}", ""]
    elif stints:
        sp, fit = stints["pit"], stints["fit"]
        st = sp["t_total"]
        lines += ["## The stint race (`stints/`): compounds, fuel load, safety cars",
                  "- the driver fine-tuned on every compound with safety-car laps: "
                  + race_line("held out", stints["driver"].get("race"))[2:],
                  f"- the race fitted to it: {fit['tank_laps']}-lap tank, fit RMS "
                  f"{', '.join(f'{c} {v:.2f} s' for c, v in fit['rms_s'].items())}",
                  f"- the stint strategist on 1,000 sampled races: T_total {st['learned']:.2f} s, expectimax "
                  f"{st['expectimax']:.2f} s ({100 * sp['gap_to_expectimax']:+.2f} %), best fixed rule "
                  f"{st['best_fixed_rule']:.2f} s, open-loop plan {st['open_loop_plan']:.2f} s, hindsight "
                  f"{st['hindsight']:.2f} s", "",
                  stints["race"]["text"].split("\n", 2)[-1].strip(), ""]
    return "\n".join(lines)
