"""`jaxrace train driver`: the host loop around the driver's compiled chunks.

Per chunk: one call of a compiled program (K updates), then a progress-bar update, one line appended to
`metrics.jsonl`, a checkpoint (`checkpoint.npz` + `.json`, the actor and critic, replaced each chunk) and the
whole training state (`resume.npz`: params, optimiser, envs, LSTM carries, keys, the loop's position; one atomic
file). `--resume` continues from it after a crash, `kill -9` or Ctrl-C, losing at most the chunk that was
running, and ends with the same parameters as a run that was never stopped.
At the end: `driver.npz` + `driver.json` (the actor: all a race needs), `curve.png`, and a race report on
held-out tracks. The env batch is sharded over the CPU host devices so both cores work.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

from jaxrace.cli import UsageError

PRESETS = ("default", "small", "tiny")
VALIDATION_SEEDS = range(2000, 2010)  # model selection only: never the held-out seeds a report races


def driver_preset(name: str):
    """default: what `make train` runs (~40 min on 2 cores); small: a few minutes; tiny: seconds (tests)."""
    from jaxrace.ppo import PPOConfig
    from jaxrace.train import DriverConfig

    if name == "default":
        return DriverConfig()
    if name == "small":
        return DriverConfig(num_updates=40, imitation_updates=40, track_pool=16)
    if name == "tiny":
        return DriverConfig(num_envs=8, num_steps=16, action_repeat=4, num_updates=4, updates_per_chunk=2,
                            imitation_updates=4, hidden=32, track_pool=2, max_decisions=200, num_laps=1,
                            ppo=PPOConfig(learning_rate=2.5e-4, anneal_lr=False, num_epochs=1, num_minibatches=2))
    raise UsageError(f"preset must be one of {PRESETS}, got {name!r}")


def run_train_driver(args) -> dict:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    resume = getattr(args, "resume", False)
    if not args.force and not resume and (out / "driver.npz").exists():
        raise UsageError(f"{out / 'driver.npz'} already exists (pass --force to replace it)")
    config = driver_preset(args.preset)
    overrides = {k: v for k, v in (("num_updates", args.updates), ("imitation_updates", args.imitation_updates),
                                   ("num_envs", args.envs), ("box_request_rate", args.box_rate)) if v is not None}
    init_from = None
    if args.init_from:
        init_from = Path(args.init_from)
        init_from = init_from.with_suffix("") if init_from.suffix in (".npz", ".json") else init_from
        if not init_from.with_suffix(".npz").is_file():
            raise UsageError(f"--init-from: no file {init_from.with_suffix('.npz')}")
    try:
        config = dataclasses.replace(config, **overrides)
    except ValueError as err:
        raise UsageError(str(err)) from None
    out.mkdir(parents=True, exist_ok=True)
    return train_driver(config, out, seed=args.seed, devices=args.devices, eval_seeds=args.eval_seeds,
                        quiet=args.json, validation_seeds=args.validation_seeds, init_from=init_from,
                        resume=resume)


def _host_devices(wanted: int):
    import jax

    return jax.devices("cpu")[: max(1, wanted)]


KILL_AFTER_CHUNKS = "JAXRACE_KILL_AFTER_CHUNKS"  # tests: SIGKILL this process after that many chunks


def train_driver(config, out: Path, seed: int = 0, devices: int = 1, eval_seeds=range(1000, 1020),
                 quiet: bool = False, validation_seeds=VALIDATION_SEEDS, init_from: Path | None = None,
                 resume: bool = False) -> dict:
    """The host loop around the compiled chunks (see module docstring). init_from: a driver export of the
    same architecture to start the actor from (fine-tuning); the critic starts fresh. resume: continue from
    OUT/resume.npz (same config and seed)."""
    import os
    import signal

    import jax
    import numpy as np
    from tqdm import tqdm

    from jaxrace import checkpoint, export, train, viz

    start = time.perf_counter()
    trainer = train.make_trainer(config)
    env_params = trainer.env_params()
    profiles = trainer.profiles(env_params)
    mesh_devices = _host_devices(devices)
    if config.num_envs % len(mesh_devices):
        mesh_devices = mesh_devices[:1]
    runner = trainer.init(jax.random.PRNGKey(seed), env_params)
    if init_from is not None:
        runner = _start_from(export, runner, init_from, config)
    runner = train.shard_runner(runner, mesh_devices)
    phases = [("imitation", config.imitation_updates, True), ("ppo", config.num_updates, False)]
    metrics_path = out / "metrics.jsonl"
    state_path = out / "resume.npz"
    identity = {"config": export.config_to_dict(config), "seed": seed, "devices": len(mesh_devices),
                "init_from": None if init_from is None else str(init_from)}
    at = {"phase": 0, "chunk": 0, "done_updates": 0, "compile_s": 0.0, "chunk_s": 0.0, "rows": 0}
    history = []
    if resume:
        saved = _saved_position(checkpoint, state_path)
        if saved["identity"] != json.loads(json.dumps(identity)):
            raise UsageError(f"--resume: {state_path} was written by another run (config, seed, devices or "
                             f"--init-from differ); start afresh without --resume")
        at = saved["at"]
        rows = metrics_path.read_text().splitlines() if metrics_path.is_file() else []
        history = [json.loads(line) for line in rows[: at["rows"]]]  # rows after the saved chunk are dropped
        if len(history) != at["rows"]:
            raise UsageError(f"--resume: {metrics_path} has fewer rows than {state_path} expects")
    metrics_path.write_text("".join(json.dumps(row) + "\n" for row in history))
    decisions_per_update = config.num_envs * config.num_steps
    compile_s, chunk_s, done_updates = at["compile_s"], at["chunk_s"], at["done_updates"]
    total = sum(n for _, n, _ in phases)
    bar = tqdm(total=total, initial=done_updates, desc="train driver", unit="update", file=sys.stderr,
               disable=quiet)
    kill_after = int(os.environ.get(KILL_AFTER_CHUNKS, "0"))
    chunks_run = 0
    with _stop_on_ctrl_c() as stop:
        for phase_index, (phase, n_updates, imitation) in enumerate(phases):
            if n_updates == 0 or phase_index < at["phase"]:
                continue
            runner = train.shard_runner(trainer.with_optimizer(runner, imitation=imitation), mesh_devices)
            chunk = trainer.make_chunk(imitation=imitation)
            first_chunk = 0
            if resume and phase_index == at["phase"]:
                # the saved state came out of this phase's chunk: its output's shapes are the template
                template = jax.eval_shape(lambda r, chunk=chunk: chunk(r, env_params, profiles, 0)[0], runner)
                runner, _ = checkpoint.load_state(state_path, template)
                runner = train.shard_runner(jax.tree_util.tree_map(jax.numpy.asarray, runner), mesh_devices)
                first_chunk = at["chunk"]
            t0 = time.perf_counter()
            compiled = chunk.lower(runner, env_params, profiles, 0).compile()
            compile_s += time.perf_counter() - t0
            n_chunks = -(-n_updates // config.updates_per_chunk)
            for index in range(first_chunk, n_chunks):
                t0 = time.perf_counter()
                runner, metrics = compiled(runner, env_params, profiles, index)
                # XLA may hand some leaves back laid out differently (e.g. empty arrays): re-place them so the
                # next call matches the compiled input shardings (a no-op for leaves already in place)
                runner = train.shard_runner(runner, mesh_devices)
                metrics = jax.tree_util.tree_map(lambda x: np.asarray(x).mean(), metrics)  # blocks
                wall = time.perf_counter() - t0
                chunk_s += wall
                done_updates += config.updates_per_chunk
                row = {"phase": phase, "update": done_updates,
                       "decisions": done_updates * decisions_per_update,
                       "decisions_per_s": config.updates_per_chunk * decisions_per_update / wall,
                       "wall_s": time.perf_counter() - start,
                       **{k: float(v) for k, v in metrics.items()}}
                history.append(row)
                with metrics_path.open("a") as handle:
                    handle.write(json.dumps(row) + "\n")
                _checkpoint(export, out, runner, config, seed, row)
                at = {"phase": phase_index, "chunk": index + 1, "done_updates": done_updates, "compile_s": compile_s,
                      "chunk_s": chunk_s, "rows": len(history)}
                checkpoint.save_state(state_path, runner, {"identity": identity, "at": at})
                chunks_run += 1
                if kill_after and chunks_run >= kill_after:
                    os.kill(os.getpid(), signal.SIGKILL)
                if stop["asked"]:  # Ctrl-C: this chunk is saved; leave now
                    raise KeyboardInterrupt
                bar.update(config.updates_per_chunk)
                bar.set_postfix(phase=phase, sps=f"{row['decisions_per_s']:.0f}",
                                ret=f"{row['episode_return']:.1f}", laps=f"{row['laps']:.0f}",
                                lap_s=f"{row['lap_time']:.1f}", crash=f"{row['crash_rate']:.2f}")
            if imitation and config.num_updates:  # keep the warm start: the report races it beside the final driver
                _export_actor(export, out / "driver_imitation", runner, config, seed)
    bar.close()
    train_s = chunk_s  # the compiled chunks alone (decisions/s is measured over these)
    final_stem = out / ("driver_ppo" if (out / "driver_imitation.npz").is_file() else "driver")
    _export_actor(export, final_stem, runner, config, seed)
    viz.write_training_curve(out / "curve.png", history)
    selection = _select_driver(out, final_stem, quiet, validation_seeds)
    npz, meta = export.paths_for(out / "driver")
    report = {
        "out": {"params": str(npz), "metadata": str(meta), "metrics": str(metrics_path),
                "curve": str(out / "curve.png")},
        "updates": done_updates,
        "decisions": done_updates * decisions_per_update,
        "action_repeat": config.action_repeat,
        "devices": len(mesh_devices),
        "compile_s": compile_s,
        "train_s": train_s,
        "wall_s": time.perf_counter() - start,
        "decisions_per_s": done_updates * decisions_per_update / max(train_s, 1e-9),
        "final": history[-1] if history else None,
        "init_from": None if init_from is None else str(init_from) + ".npz",
        "box_request_rate": config.box_request_rate,
        "selection": selection,
    }
    if eval_seeds:
        from jaxrace.race_cli import race_seeds

        chosen = selection["chosen"] if selection else "driver"
        # each candidate once on the held-out tracks; driver.npz is a copy of the chosen one, so its race is that
        for name in ("driver_imitation", "driver_ppo") if selection else ("driver",):
            race = race_seeds(out / name, list(eval_seeds), laps=3, quiet=quiet or name != chosen)
            if selection:
                report[f"race_{name}"] = race
            if name == chosen:
                report["race"] = {**race, "driver": str(out / "driver.npz"), "candidate": chosen}
        (out / "race.json").write_text(json.dumps(report["race"], indent=1) + "\n")
    (out / "train.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    return report


def _select_driver(out: Path, final_stem: Path, quiet: bool, seeds=VALIDATION_SEEDS) -> dict | None:
    """driver.npz = the better of the warm start and the PPO result on validation tracks, judged the way it
    is used: 10-lap races with the one stop the expert's lap table plans. More races finished first, then
    the lower mean T_total over the tracks both finished. PPO trades safety for speed; a 3-lap race hid
    what that costs over a race distance."""
    import shutil

    from jaxrace import race_eval

    if final_stem.name == "driver":
        return None
    races = {name: race_eval.race_plan(out / name, list(seeds)) for name in ("driver_imitation", "driver_ppo")}
    both = [i for i in range(len(seeds)) if all(r["t_total_s"][i] is not None for r in races.values())]
    scores = {}
    for name, race in races.items():
        common = [race["t_total_s"][i] for i in both]
        scores[name] = {"finished": race["finished"], "races": len(seeds),
                        "mean_t_total_s_common": sum(common) / len(common) if common else None}
    best = max(scores, key=lambda n: (scores[n]["finished"], -(scores[n]["mean_t_total_s_common"] or 1e9)))
    for suffix in (".npz", ".json"):
        shutil.copyfile((out / best).with_suffix(suffix), (out / "driver").with_suffix(suffix))
    if not quiet:
        print(f"validation tracks {list(seeds)} (10 laps, one stop): {scores}; driver.npz = {best}", file=sys.stderr)
    return {"validation_seeds": list(seeds), "laps": race_eval.VALIDATION_LAPS, "plan": races["driver_ppo"]["plan"],
            "scores": scores, "chosen": best}


class _stop_on_ctrl_c:
    """Within the block, the first Ctrl-C (SIGINT) only asks to stop: the loop finishes and saves its chunk,
    then raises KeyboardInterrupt; a second one interrupts at once. (Outside the main thread: no handler.)"""

    def __enter__(self):
        import signal
        import threading

        self.flag = {"asked": False}
        self.previous = None
        if threading.current_thread() is threading.main_thread():
            def ask(signum, frame):
                if self.flag["asked"]:
                    raise KeyboardInterrupt
                self.flag["asked"] = True
                print("\nstopping after this chunk (Ctrl-C again to stop at once)", file=sys.stderr)

            self.previous = signal.signal(signal.SIGINT, ask)
        return self.flag

    def __exit__(self, *exc):
        import signal

        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
        return False


def _saved_position(checkpoint, state_path: Path) -> dict:
    """The host-loop position stored in resume.npz."""
    if not state_path.is_file():
        raise UsageError(f"--resume: no {state_path} (nothing to resume; start without --resume)")
    try:
        return checkpoint.read_position(state_path)
    except checkpoint.ExportError as err:
        raise UsageError(f"--resume: {err}") from None


def _start_from(export, runner, stem: Path, config):
    """The runner with its actor replaced by an export's (architecture checked array by array)."""
    meta = export.load_metadata(stem)
    if meta.get("layer") != "driver":
        raise UsageError(f"--init-from: {stem}.json is not a driver export")
    for key in ("frame_size", "view_metres", "action_repeat"):
        if meta["env"].get(key) != getattr(config, key):
            raise UsageError(f"--init-from: the export's {key} is {meta['env'].get(key)}, this run's "
                             f"{getattr(config, key)}")
    try:
        actor, _ = export.load_params(stem, template=runner.train_state.params["actor"])
    except export.ExportError as err:
        raise UsageError(f"--init-from: {err}") from None
    params = {**runner.train_state.params, "actor": actor}
    return runner.replace(train_state=runner.train_state.replace(params=params))


def _export_actor(export, stem: Path, runner, config, seed: int):
    import jax
    import numpy as np

    actor_params = jax.tree_util.tree_map(np.asarray, runner.train_state.params["actor"])
    return export.save_params(stem, actor_params, driver_metadata(config, seed), force=True)


def driver_metadata(config, seed: int) -> dict:
    from jaxrace import export

    return {
        "layer": "driver",
        "network": {"class": "DriverActor", "encoder": config.encoder, "hidden": config.hidden,
                    "extra_inputs": 1 if config.box_input else 0},
        "env": {"frame_size": config.frame_size, "view_metres": config.view_metres,
                "action_repeat": config.action_repeat},
        "config": export.config_to_dict(config),
        "seed": seed,
    }


def _checkpoint(export, out: Path, runner, config, seed: int, row: dict) -> None:
    import jax
    import numpy as np

    params = jax.tree_util.tree_map(np.asarray, runner.train_state.params)
    export.save_params(out / "checkpoint", params, {**driver_metadata(config, seed), "at": row}, force=True)


def run_train_all(args) -> dict:
    """`jaxrace train all` (what `make train` runs): the driver, then the lap table measured with it, then the
    strategist trained on that table, and a short race report, all in one run directory."""
    from jaxrace import pit_train
    from jaxrace.calibrate_cli import DEFAULT_FUEL, DEFAULT_TIRE, measure_table, parse_levels, write_table
    from jaxrace.train_cli import train_pit_to

    out = Path(args.out)
    if getattr(args, "reuse_driver", False):
        if not (out / "train.json").is_file() or not (out / "driver.npz").is_file():
            raise UsageError(f"--reuse-driver: no trained driver in {out} (driver.npz + train.json)")
        driver = json.loads((out / "train.json").read_text())
    else:
        driver = run_train_driver(args)
    table_path = out / "lap_table.json"
    print("measuring the lap table with the trained driver ...", file=sys.stderr)
    try:
        table_report = measure_table(parse_levels(DEFAULT_FUEL, "fuel"), parse_levels(DEFAULT_TIRE, "tire"),
                                     driver=out / "driver")
        table_source = str(table_path)
    except UsageError as err:
        # a driver too weak to lap every grid point leaves no usable table: fall back to the expert's, and say so
        print(f"  {err}; the strategist uses the packaged expert table instead", file=sys.stderr)
        table_report, table_source = None, "expert"
    if table_report is not None:
        write_table(table_path, table_report)
    pit = train_pit_to(out, pit_train.preset("fast"), table_spec=table_source, seeds=8, seed=args.seed,
                       preset="fast", reward="race_time", force=True, quiet=args.json)
    report = {"driver": driver, "lap_table": table_source, "pit": pit}
    _write_reward_curves(out, pit)
    # Then both layers together, warm-started from the pair just trained apart (jaxrace.joint): on 20 held-out
    # tracks the joint pair finished as often and 1.2 % faster (experiments/results/joint_20). The race report
    # races the joint pair, with the pair trained apart beside it.
    report["joint"] = _train_joint_phase(out, args)
    report["race"] = hierarchical_race(out, seed=RACE_SEED, quiet=args.json, driver=out / "joint" / "driver",
                                       pit=out / "joint" / "pit", versus=(out / "driver", out / "pit"),
                                       table=table_path if table_report is not None else None)
    (out / "report.md").write_text(race_report_markdown(report))
    if not args.json:
        print((out / "report.md").read_text())
    return report


RACE_SEED = 1000  # the held-out track of the 10-lap race report at the end of `train all`


def _train_joint_phase(out: Path, args) -> dict:
    """`train all`'s last phase: OUT/joint/, the joint preset on the driver's architecture and tracks."""
    from jaxrace.joint_cli import joint_preset, train_joint

    driver_config = driver_preset(args.preset)
    config = joint_preset("tiny" if args.preset == "tiny" else "default")
    same = {name: getattr(driver_config, name) for name in ("encoder", "hidden", "frame_size", "view_metres",
                                                             "action_repeat", "track", "track_pool", "track_seed")}
    config = dataclasses.replace(config, driver=dataclasses.replace(config.driver, **same))
    (out / "joint").mkdir(parents=True, exist_ok=True)
    print("training both layers together (joint) ...", file=sys.stderr)
    return train_joint(config, out / "joint", seed=args.seed, driver_stem=out / "driver", pit_stem=out / "pit",
                       quiet=args.json, preset="tiny" if args.preset == "tiny" else "default")


def hierarchical_race(out: Path, seed: int = RACE_SEED, quiet: bool = False, driver: Path | None = None,
                      pit: Path | None = None, versus: tuple | None = None, table: Path | None = None) -> dict:
    """The 10-lap race report of the run's driver and strategist (stems; default OUT/driver, OUT/pit) on a
    held-out track, in OUT/race/; versus: another (driver, pit) pair raced beside them; table: the lap table
    the baselines plan on (default: the one beside the strategist, else the expert's)."""
    from jaxrace.cli import build_parser
    from jaxrace.hierarchy_cli import race_report

    driver = out / "driver" if driver is None else driver
    pit = out / "pit" if pit is None else pit
    race_dir = out / "race"
    argv = ["race", "--driver", f"{driver}.npz", "--pit", f"{pit}.npz", "--seed", str(seed), "--out", str(race_dir),
            "--gif", str(race_dir / "pit_lap.gif"), "--force"] + (["--json"] if quiet else [])
    if versus is not None:
        argv += ["--versus", f"{versus[0]}.npz,{versus[1]}.npz"]
    if table is not None:
        argv += ["--table", str(table)]
    args = build_parser().parse_args(argv)
    race_dir.mkdir(parents=True, exist_ok=True)
    report = race_report(args, driver, pit, [seed], 10)
    return {"dir": str(race_dir), "ranking": report["ranking"], "targets": report.get("targets"),
            "t_total_s": {e["name"]: e["t_total_mean_s"] for e in report["entries"]},
            "text": (race_dir / "race.md").read_text()}


def _write_reward_curves(out: Path, pit: dict) -> None:
    """OUT/reward_curves.png: reward per update and cumulative reward of both layers (the paper's Fig. 3-4)."""
    from jaxrace import viz

    history = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if line.strip()] \
        if (out / "metrics.jsonl").is_file() else None
    viz.write_reward_curves(out / "reward_curves.png", pit.get("reward_per_update"), history or None)


def race_report_markdown(report: dict) -> str:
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
    return "\n".join(lines)
