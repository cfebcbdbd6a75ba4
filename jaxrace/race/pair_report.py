"""The hierarchical race report of a driver and a strategist export: the lineup of baselines raced on the same
held-out tracks (jaxrace.race.report), another pair beside them (versus), a human's laps; its text and files.

Figures (plots, the pit-lap GIF) are drawn by a `figures` object the caller hands in (jaxrace.viz.Figures):
this floor never imports the viz face.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from jaxrace.errors import ConfigError
from jaxrace.io.files import atomic_write_text
from jaxrace.learn.artifacts import (
    is_stint_pit,
    load_driver,
    load_physical_table,
    load_pit,
    saved_camera,
    saved_track_config,
)
from jaxrace.race import report as race_eval
from jaxrace.race.full_race import PitStrategy
from jaxrace.sim import strategy

VERSUS = "versus: other driver + strategist"


@dataclasses.dataclass(frozen=True)
class Tables:
    """The lap tables a report plans on: the learned driver's (DP plan, best threshold) and the expert's."""

    driver: strategy.LapTable
    driver_source: str
    lap_length_m: float | None  # the mean lap length the driver's table was measured on (None: not known)
    expert: strategy.LapTable
    expert_source: str


def resolve_tables(table: Path | None, pit: Path, mode: str) -> Tables:
    """The given table, else the lap_table.json beside the strategist, else the packaged expert table.

    The baselines always plan on physical-mode tables. In paper mode no lap table is meaningful: lap time does not
    depend on the levels and an empty tank has no effect, so the optimum there is never to stop; the baselines are
    then the physical plans raced under the paper's rates, and the report says so."""
    if table is not None:
        driver_table, driver_source, length = load_physical_table(Path(table))
    elif (pit.parent / "lap_table.json").is_file():
        driver_table, driver_source, length = load_physical_table(pit.parent / "lap_table.json")
    else:
        driver_table = driver_source = length = None
    expert_table, expert_source = strategy.default_lap_table(), f"packaged {strategy.DEFAULT_TABLE}"
    expert_length = strategy.packaged_lap_length()
    if mode == "paper":
        driver_source = f"{driver_source} (physical; raced under the paper's constant rates)" if driver_source \
            else None
        expert_source += " (physical; raced under the paper's constant rates)"
    if driver_table is None:
        driver_table, driver_source = expert_table, f"{expert_source} (no lap table beside --pit)"
        length = expert_length
    return Tables(driver_table, driver_source, length, expert_table, expert_source)


@dataclasses.dataclass(frozen=True)
class Pair:
    """A driver and a strategist export, loaded: `race` holds the keyword arguments the racing functions take."""

    race: dict
    meta: dict  # the driver's metadata
    pit_meta: dict


def load_pair(driver: Path, pit: Path, stints_ok: bool = False) -> Pair:
    actor, actor_params, meta = load_driver(driver)
    pit_net, pit_params, pit_meta = load_pit(pit, stints_ok=stints_ok)
    return Pair({"actor": actor, "actor_params": actor_params, "driver_env": meta["env"], "pit_net": pit_net,
                 "pit_params": pit_params, "pit_obs_dim": pit_meta["network"]["obs_dim"]}, meta, pit_meta)


def hierarchical_report(driver: Path, pit: Path, seeds: list[int], laps: int, *, mode: str = "physical",
                        thresholds=race_eval.DEFAULT_THRESHOLDS, table: Path | None = None,
                        versus: tuple[Path, Path] | None = None, human: dict | None = None,
                        pair: Pair | None = None, tables: Tables | None = None,
                        sc_rate: float = 0.0) -> race_eval.RaceReport:
    """The single-car report (with the traces of the first track) of the pair (driver, pit) on `seeds`.
    pair, tables: already loaded (load_pair, resolve_tables) by a caller that needs them again. sc_rate: the
    safety car's chance on each lap it may start on; every entry on a track meets the same draw."""
    if not 0.0 <= sc_rate <= 1.0:
        raise ConfigError(f"sc_rate must be a probability in [0, 1], got {sc_rate}")
    start = time.perf_counter()
    pair = load_pair(driver, pit) if pair is None else pair
    tables = resolve_tables(table, pit, mode) if tables is None else tables
    meta = pair.meta
    track_cfg = saved_track_config(meta)
    reward_mode = pair.pit_meta.get("config", {}).get("env", {}).get("reward_mode", "race_time")
    entries = race_eval.lineup(laps, tables.driver, tables.expert, learned_pit=True, thresholds=thresholds,
                               reward_mode=reward_mode, track_dp=tables.lap_length_m is not None)
    logs = race_eval.race_entries(entries, seeds, track_cfg=track_cfg, mode=mode, laps=laps, **pair.race,
                                  driver_table=tables.driver, expert_table=tables.expert,
                                  table_length_m=tables.lap_length_m, sc_rate=sc_rate)
    if versus is not None:  # the other pair's hierarchical race, same tracks, same program shape
        other = load_pair(*versus)
        # the same tracks and frames (each pair races with its own steering ratio, which its export records)
        shape = lambda m: {**m["env"], **saved_camera(m), "steer_grip": None}
        if saved_track_config(other.meta) != track_cfg or shape(other.meta) != shape(meta):
            raise ConfigError(f"the versus pair's driver {versus[0]} was trained on another kind of track or frame "
                              f"than {driver}")
        entry = race_eval.Entry(race_eval.Kind.VERSUS, VERSUS, "learned", PitStrategy.learned(laps),
                                f"{versus[0]}.npz + {versus[1]}.npz")
        other_logs = race_eval.race_entries([entry], seeds, track_cfg=track_cfg, mode=mode, laps=laps, **other.race,
                                            driver_table=tables.driver, expert_table=tables.expert, sc_rate=sc_rate)
        entries = entries + [dataclasses.replace(entry, driver="versus")]
        logs = {**logs, "versus": other_logs["learned"]}
    report = race_eval.summarise(entries, logs, seeds, laps, with_trace=True)
    report = report.with_about(driver=str(driver) + ".npz", pit=str(pit) + ".npz", mode=mode, pit_reward=reward_mode,
                               driver_table=tables.driver_source, expert_table=tables.expert_source,
                               sc_rate=sc_rate, wall_s=time.perf_counter() - start)
    if human is not None:
        report = dataclasses.replace(report, human=human_record(human, laps))
    return report


def grid_report(driver: Path, pit: Path, seed: int, laps: int, cars: int, *, mode: str = "physical",
                table: Path | None = None) -> race_eval.GridReport:
    """One race of `cars` cars from a grid (race_eval.race_grid)."""
    start = time.perf_counter()
    pair = load_pair(driver, pit)
    tables = resolve_tables(table, pit, mode)
    grid = race_eval.race_grid(seed, laps, cars, track_cfg=saved_track_config(pair.meta), mode=mode, **pair.race,
                               driver_table=tables.driver, expert_table=tables.expert)
    return grid.with_about(driver=str(driver) + ".npz", pit=str(pit) + ".npz", mode=mode,
                           wall_s=time.perf_counter() - start)


def pit_lap_race(pair: Pair, tables: Tables, mode: str = "physical") -> dict:
    """The keyword arguments a pit-lap GIF of the pair needs (figures.pit_lap_gif(path, seed, laps, **these))."""
    return {**pair.race, "track_cfg": saved_track_config(pair.meta), "mode": mode, "driver_table": tables.driver}


def human_record(human: dict, laps: int) -> dict:
    rows = human["laps"]
    done = [r for r in rows if r["lap_time_s"] > 0]
    finished = len(done) >= laps
    return {"seed": human["seed"], "laps": rows, "laps_done": len(done),
            "t_total_s": done[laps - 1]["race_time_s"] if finished else None,
            "stops": sum(bool(r["pitted"]) for r in rows)}


def report_text(report: race_eval.RaceReport) -> str:
    seeds, about = report.seeds, report.about
    lines = [f"hierarchical race: {report.laps} laps, {about['mode']} resources, track"
             f"{'s' if len(seeds) > 1 else ''} {seeds[0] if len(seeds) == 1 else f'{seeds[0]}-{seeds[-1]}'}",
             f"  driver {about['driver']}  strategist {about['pit']} ({about['pit_reward']} reward)",
             f"  lap tables: learned driver {about['driver_table']}; expert {about['expert_table']}"
             if "stint_race" not in about else f"  race: {about['driver_table']}, a stop "
             f"{about['stint_race']['pit_time']:.1f} s + {about['stint_race']['refuel_time']:.0f} s a tank + "
             f"{about['stint_race']['tyre_change_time']:.0f} s tyres"]
    if about.get("sc_rate"):
        lines.append(f"  safety car: a chance of {about['sc_rate']:g} on each lap from the second to the "
                     "second-to-last, one draw per track for every entry")
    lines.append("")
    for row in report.main_entries:  # the sweep is ranked only
        note = f" ({row.note})" if row.note else ""
        lines += [race_eval.lap_table_text(row.name + note, row.races[0]), ""]
    if report.human is not None:
        lines += [human_vs_model_text(report.human, report.entries[0].races[0]), ""]
    lines.append(race_eval.ranking_text(report))
    return "\n".join(lines)


def human_vs_model_text(human: dict, model: race_eval.RaceRecord) -> str:
    """Human laps beside the hierarchical agent's on the same track (the paper's human comparison)."""
    lines = [f"human vs hierarchical agent  [track {human['seed']}]",
             "  lap   human      model     fuel h/m       tire h/m     pit h/m"]
    model_laps = {r.lap: r for r in model.laps}
    for r in human["laps"]:
        m = model_laps.get(r["lap"])
        mt = f"{m.lap_time_s:7.2f} s" if m else "      -  "
        mf = f"{100 * m.fuel:5.1f}%" if m else "    - "
        mw = f"{100 * m.tire:5.1f}%" if m else "    - "
        mp = ("yes" if m.pit else "no") if m else "-"
        lines.append(f"  {r['lap']:>3}  {r['lap_time_s']:7.2f} s  {mt}  {100 * r['fuel']:5.1f}%/{mf}  "
                     f"{100 * r['tire']:5.1f}%/{mw}  {'yes' if r['pitted'] else 'no'}/{mp}")
    h = "DNF" if human["t_total_s"] is None else f"{human['t_total_s']:.2f} s"
    m = "DNF" if model.t_total_s is None else f"{model.t_total_s:.2f} s"
    lines.append(f"  T_total human {h} | model {m}")
    return "\n".join(lines)


def write_report_files(out: Path, report: race_eval.RaceReport, text: str) -> None:
    """race.json (compact, with the traces) and race.md."""
    atomic_write_text(out / "race.json", json.dumps(report.to_dict(), separators=(",", ":"), default=float) + "\n")
    atomic_write_text(out / "race.md", "# jaxrace race report\n\n```\n" + text + "\n```\n")


def write_grid_files(out: Path, grid: race_eval.GridReport, text: str) -> None:
    atomic_write_text(out / "race.json", json.dumps(grid.to_dict(), indent=1, default=float) + "\n")
    atomic_write_text(out / "race.md", "# jaxrace grid race\n\n```\n" + text + "\n```\n")


def race_report(driver: Path, pit: Path, seeds: list[int], laps: int | None, *, out: Path | None = None,
                gif: Path | None = None, figures=None, mode: str = "physical", table: Path | None = None,
                **report_options) -> tuple[race_eval.RaceReport, str]:
    """(report, text): hierarchical_report, and with `out` its files and plots, with `gif` the pit-lap GIF
    (both drawn by `figures`; none without it). report.about["gif"] describes the GIF when one was written.
    A strategist of the stint race (compounds, fuel, safety cars) races its own lineup (race.stint_report).
    laps None: the strategist's race's (10 for a lap-table strategist)."""
    pair = load_pair(driver, pit, stints_ok=True)
    if is_stint_pit(pair.pit_meta):
        from jaxrace.race import stint_report

        for name in ("versus", "human"):
            if report_options.get(name) is not None:
                raise ConfigError(f"{name} belongs to the lap-table strategist's report, not yet to a stint one")
        if table is not None:
            raise ConfigError("a stint strategist's report plans on its own race: no lap table")
        report = stint_report.stint_report(pair, pit, seeds, laps, mode=mode, sc_rate=report_options.get("sc_rate"))
        report = report.with_about(driver=str(driver) + ".npz")
        laps = report.laps
    else:
        tables = resolve_tables(table, pit, mode)
        options = {**report_options, "sc_rate": report_options.get("sc_rate") or 0.0}
        laps = 10 if laps is None else laps
        report = hierarchical_report(driver, pit, seeds, laps, mode=mode, table=table, pair=pair, tables=tables,
                                     **options)
    text = report_text(report)
    if out is not None:
        write_report_files(out, report, text)
        if figures is not None:
            figures.race_plots(out, report)
    if gif is not None and figures is not None:
        if is_stint_pit(pair.pit_meta):
            from jaxrace.race import stint_report

            race = stint_report.gif_race(pair, mode, report_options.get("sc_rate"))
        else:
            race = pit_lap_race(pair, tables, mode)
        report = report.with_about(gif=figures.pit_lap_gif(Path(gif), seeds[0], laps, **race))
    return report, text
