"""`jaxrace race --pit`: the hierarchical race report (the face; the racing is jaxrace.race_eval / hierarchy).

Prints the paper's Table 1 for the hierarchical agent and each baseline on the first track, then the ranking
over all tracks; with --out writes race.json, race.md and PNG plots; with --gif a GIF of the pit-stop lap.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

from jaxrace.cli import UsageError


def parse_thresholds(text: str) -> tuple:
    if not text.strip():
        return ()
    try:
        values = tuple(float(t) for t in text.split(","))
    except ValueError:
        raise UsageError(f"--thresholds must be comma-separated numbers in (0, 1), got {text!r}") from None
    if any(not 0.0 < t < 1.0 for t in values):
        raise UsageError(f"--thresholds must lie in (0, 1), got {text!r}")
    return values


def _check_out(args) -> Path | None:
    from jaxrace.cli import check_out_dir

    out = Path(args.out) if args.out else None
    if out is not None:
        check_out_dir(out)
        if (out / "race.json").exists() and not args.force:
            raise UsageError(f"{out / 'race.json'} exists (pass --force to replace it)")
    if args.gif is not None:
        gif = Path(args.gif)
        if gif.suffix.lower() != ".gif":
            raise UsageError(f"--gif must be a .gif file, got {args.gif!r}")
        into_out = out is not None and gif.parent.resolve() == out.resolve()  # --out is made before the GIF
        if not gif.parent.exists() and not into_out:
            raise UsageError(f"--gif: folder {str(gif.parent)!r} does not exist")
        if gif.exists() and not args.force:
            raise UsageError(f"{gif} exists (pass --force to replace it)")
    return out


def load_pit(stem: Path):
    """(PitMLP, params, metadata) from an export written by `jaxrace train pit`."""
    import jax
    import jax.numpy as jnp

    from jaxrace import export
    from jaxrace.networks import PitMLP

    try:
        meta = export.load_metadata(stem)
    except export.ExportError as err:
        raise UsageError(str(err)) from None
    if meta.get("layer") != "pit":
        raise UsageError(f"{stem}.json is not a strategist export (layer {meta.get('layer')!r})")
    net = meta["network"]
    if net.get("obs_dim") not in (3, 5, 6):
        raise UsageError(f"{stem}: the race needs a strategist that reads fuel, tire, laps left (obs_dim 3) and "
                         f"optionally the lap's fuel and wear (5) and the last lap time (6), got obs_dim "
                         f"{net.get('obs_dim')}")
    network = PitMLP(hidden=tuple(net["hidden"]))
    template = network.init(jax.random.PRNGKey(0), jnp.zeros((net["obs_dim"],), jnp.float32))
    try:
        params, meta = export.load_params(stem, template=template)
    except export.ExportError as err:
        raise UsageError(str(err)) from None
    return network, params, meta


def _table_file(path: Path, mode: str):
    from jaxrace.train_cli import load_table

    table, source = load_table(str(path))
    saved = json.loads(path.read_text())
    saved_mode = saved.get("resource_mode", "physical")
    if saved_mode != "physical":
        raise UsageError(f"{path} was measured in {saved_mode!r} resource mode; the baselines plan on a "
                         f"physical-mode table")
    return table, source, saved.get("lap_length_m")


def resolve_tables(args, pit: Path, mode: str):
    """(driver table, its source, its mean lap length in m, expert table, its source).

    The baselines always plan on physical-mode tables. In paper mode no lap table is meaningful: lap time does not
    depend on the levels and an empty tank has no effect, so the optimum there is never to stop; the baselines are
    then the physical plans raced under the paper's rates, and the report says so."""
    from jaxrace import strategy

    if args.table is not None:
        path = Path(args.table)
        if not path.is_file():
            raise UsageError(f"--table: no file {path}")
        driver_table, driver_source, length = _table_file(path, mode)
    elif (pit.parent / "lap_table.json").is_file():
        driver_table, driver_source, length = _table_file(pit.parent / "lap_table.json", mode)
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
    return driver_table, driver_source, length, expert_table, expert_source


VERSUS = "versus: other driver + strategist"


def _versus_pair(text: str | None):
    """(driver stem, pit stem) from --versus DRIVER,PIT, both files checked."""
    if not text:
        return None
    from jaxrace.race_cli import export_stem

    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise UsageError(f"--versus takes DRIVER,PIT (two exports), got {text!r}")
    return tuple(export_stem(part, "--versus") for part in parts)


def race_report(args, driver: Path, pit: Path, seeds: list[int], laps: int) -> dict:
    from jaxrace import race_eval
    from jaxrace.hierarchy import PitStrategy
    from jaxrace.race_cli import load_driver, saved_track_config

    thresholds = parse_thresholds(args.thresholds)
    out = _check_out(args)
    human = None
    if args.human:
        from jaxrace.play import read_laps_csv

        try:
            human = read_laps_csv(args.human)
        except (OSError, ValueError) as err:
            raise UsageError(f"--human: {err}") from None
        if len(seeds) != 1 or human["seed"] != seeds[0]:
            raise UsageError(f"--human: {args.human} was driven on track {human['seed']}; race it with "
                             f"--seed {human['seed']}")
    versus = _versus_pair(args.versus)
    start = time.perf_counter()
    actor, actor_params, meta = load_driver(driver)
    pit_net, pit_params, pit_meta = load_pit(pit)
    mode = args.mode
    driver_table, driver_source, table_length, expert_table, expert_source = resolve_tables(args, pit, mode)
    track_cfg = saved_track_config(meta)
    reward_mode = pit_meta.get("config", {}).get("env", {}).get("reward_mode", "race_time")
    if args.cars > 1:
        grid = race_eval.race_grid(seeds[0], laps, args.cars, track_cfg=track_cfg, mode=mode, actor=actor,
                                   actor_params=actor_params, driver_env=meta["env"], pit_net=pit_net,
                                   pit_params=pit_params, pit_obs_dim=pit_meta["network"]["obs_dim"],
                                   driver_table=driver_table, expert_table=expert_table)
        grid.update({"driver": str(driver) + ".npz", "pit": str(pit) + ".npz", "mode": mode,
                     "wall_s": time.perf_counter() - start})
        return _grid_report(args, out, grid)
    entries = race_eval.lineup(laps, driver_table, expert_table, learned_pit=True, thresholds=thresholds,
                               reward_mode=reward_mode, track_dp=table_length is not None)
    logs = race_eval.race_entries(entries, seeds, track_cfg=track_cfg, mode=mode, laps=laps, actor=actor,
                                  actor_params=actor_params, driver_env=meta["env"], pit_net=pit_net,
                                  pit_params=pit_params, pit_obs_dim=pit_meta["network"]["obs_dim"],
                                  driver_table=driver_table, expert_table=expert_table,
                                  table_length_m=table_length)
    if versus is not None:  # the other pair's hierarchical race, same tracks, same program shape
        other_actor, other_params, other_meta = load_driver(versus[0])
        other_net, other_pit, other_pit_meta = load_pit(versus[1])
        if saved_track_config(other_meta) != track_cfg or other_meta["env"] != meta["env"]:
            raise UsageError(f"--versus: {versus[0]} was trained on another kind of track or frame than {driver}")
        other = race_eval.Entry(VERSUS, "learned", PitStrategy.learned(laps), f"{versus[0]}.npz + {versus[1]}.npz")
        other_logs = race_eval.race_entries(
            [other], seeds, track_cfg=track_cfg, mode=mode, laps=laps, actor=other_actor,
            actor_params=other_params, driver_env=other_meta["env"], pit_net=other_net, pit_params=other_pit,
            pit_obs_dim=other_pit_meta["network"]["obs_dim"], driver_table=driver_table, expert_table=expert_table)
        entries = entries + [dataclasses.replace(other, driver="versus")]
        logs = {**logs, "versus": other_logs["learned"]}
    report = race_eval.summarise(entries, logs, seeds, laps, with_trace=True)
    report.update({"driver": str(driver) + ".npz", "pit": str(pit) + ".npz", "mode": mode,
                   "pit_reward": reward_mode, "driver_table": driver_source, "expert_table": expert_source,
                   "wall_s": time.perf_counter() - start})
    if human is not None:
        report["human"] = human_record(human, laps)
    text = report_text(report)
    if not args.json:
        print(text)
    if out is not None:
        write_outputs(out, report, text)
    if args.gif:
        from jaxrace import race_gif

        gif = race_gif.write_pit_lap_gif(Path(args.gif), seeds[0], laps, track_cfg=track_cfg, mode=mode,
                                         actor=actor, actor_params=actor_params, driver_env=meta["env"],
                                         pit_net=pit_net, pit_params=pit_params, driver_table=driver_table,
                                         pit_obs_dim=pit_meta["network"]["obs_dim"])
        report["gif"] = gif
        if not args.json:
            print(f"wrote {gif['path']} ({gif['frames']} frames, lap {gif['lap']})")
    return _without_traces(report)


def _without_traces(report: dict) -> dict:
    """The --json object: everything but the per-race traces (they are in race.json)."""
    slim = dict(report)
    slim["entries"] = [{**e, "races": [{k: v for k, v in r.items() if k != "trace"} for r in e["races"]]}
                       for e in report["entries"]]
    return slim


def human_record(human: dict, laps: int) -> dict:
    rows = human["laps"]
    done = [r for r in rows if r["lap_time_s"] > 0]
    finished = len(done) >= laps
    return {"seed": human["seed"], "laps": rows, "laps_done": len(done),
            "t_total_s": done[laps - 1]["race_time_s"] if finished else None,
            "stops": sum(bool(r["pitted"]) for r in rows)}


def report_text(report: dict) -> str:
    from jaxrace import race_eval

    seeds = report["seeds"]
    lines = [f"hierarchical race: {report['laps']} laps, {report['mode']} resources, track"
             f"{'s' if len(seeds) > 1 else ''} {seeds[0] if len(seeds) == 1 else f'{seeds[0]}-{seeds[-1]}'}",
             f"  driver {report['driver']}  strategist {report['pit']} ({report['pit_reward']} reward)",
             f"  lap tables: learned driver {report['driver_table']}; expert {report['expert_table']}", ""]
    for row in (r for r in report["entries"] if not r["sweep"]):  # the sweep is ranked only
        note = f" ({row['note']})" if row["note"] else ""
        lines += [race_eval.lap_table_text(row["name"] + note, row["races"][0]), ""]
    human = report.get("human")
    if human is not None:
        lines += [human_vs_model_text(human, report["entries"][0]["races"][0]), ""]
    lines.append(race_eval.ranking_text(report))
    return "\n".join(lines)


def human_vs_model_text(human: dict, model: dict) -> str:
    """Human laps beside the hierarchical agent's on the same track (the paper's human comparison)."""
    lines = [f"human vs hierarchical agent  [track {human['seed']}]",
             "  lap   human      model     fuel h/m       tire h/m     pit h/m"]
    model_laps = {r["lap"]: r for r in model["laps"]}
    for r in human["laps"]:
        m = model_laps.get(r["lap"])
        mt = f"{m['lap_time_s']:7.2f} s" if m else "      -  "
        mf = f"{100 * m['fuel']:5.1f}%" if m else "    - "
        mw = f"{100 * m['tire']:5.1f}%" if m else "    - "
        mp = ("yes" if m["pit"] else "no") if m else "-"
        lines.append(f"  {r['lap']:>3}  {r['lap_time_s']:7.2f} s  {mt}  {100 * r['fuel']:5.1f}%/{mf}  "
                     f"{100 * r['tire']:5.1f}%/{mw}  {'yes' if r['pitted'] else 'no'}/{mp}")
    h = "DNF" if human["t_total_s"] is None else f"{human['t_total_s']:.2f} s"
    m = "DNF" if model["t_total_s"] is None else f"{model['t_total_s']:.2f} s"
    lines.append(f"  T_total human {h} | model {m}")
    return "\n".join(lines)


def write_outputs(out: Path, report: dict, text: str) -> None:
    """race.json (with traces), race.md, and the plots (when the viz extra is installed)."""
    from jaxrace.export import atomic_write_text

    out.mkdir(parents=True, exist_ok=True)
    # compact: the traces are long lists of numbers
    atomic_write_text(out / "race.json", json.dumps(report, separators=(",", ":"), default=float) + "\n")
    atomic_write_text(out / "race.md", "# jaxrace race report\n\n```\n" + text + "\n```\n")
    try:
        from jaxrace import viz
    except ImportError:  # pragma: no cover
        return
    try:
        viz.write_race_lap_times(out / "race_lap_times.png", report)
        viz.write_race_resources(out / "race_resources.png", report)
    except ImportError as err:
        print(f"plots skipped ({err}); install the viz extra: pip install -e '.[viz]'", file=sys.stderr)


def _grid_report(args, out, grid: dict) -> dict:
    """Print and write a grid race (race_eval.race_grid)."""
    from jaxrace import race_eval

    text = race_eval.grid_text(grid)
    if not args.json:
        print(text)
    if out is not None:
        from jaxrace.export import atomic_write_text

        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "race.json", json.dumps(grid, indent=1, default=float) + "\n")
        atomic_write_text(out / "race.md", "# jaxrace grid race\n\n```\n" + text + "\n```\n")
    return grid
