"""`jaxrace train joint`: both layers trained together (jaxrace.joint), warm-started from the exports of the
layers trained apart, in chunks of one compiled program.

    jaxrace train joint --driver experiments/pretrained/driver.npz --pit experiments/pretrained/pit.npz \
        --updates 100 --out runs/joint

Writes OUT/driver.npz + .json (the actor, reading the box state), OUT/pit.npz + .json (the strategist, 6
inputs), OUT/metrics.jsonl (a row per chunk: both layers' losses, laps, calls, stops) and prints a summary.
Race them with `jaxrace race --driver OUT/driver.npz --pit OUT/pit.npz --versus DRIVER,PIT`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

from jaxrace.cli import UsageError

PRESETS = ("default", "tiny")


def joint_preset(name: str):
    from jaxrace import joint, ppo

    if name == "default":
        return joint.JointConfig()
    if name == "tiny":  # seconds: CI
        driver = dataclasses.replace(
            joint.JointConfig().driver, num_envs=4, num_steps=16, num_updates=4, updates_per_chunk=2,
            track_pool=2, num_laps=2, max_decisions=400, critic_warmup_updates=1,
            ppo=ppo.PPOConfig(learning_rate=2.5e-4, anneal_lr=False, num_epochs=1, num_minibatches=2))
        return joint.JointConfig(driver=driver, pit_updates_start=0)
    raise UsageError(f"joint preset must be one of {PRESETS}, got {name!r}")


def _mean(values) -> float:
    """Mean over the chunk's updates, ignoring updates without the figure (e.g. lap time with no lap done)."""
    import numpy as np

    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def _stem(path: str | None, flag: str) -> Path | None:
    from jaxrace.race_cli import export_stem

    return export_stem(path, flag) if path else None


def run_train_joint(args) -> dict:
    out = Path(args.out)
    if not args.force and (out / "driver.npz").exists():
        raise UsageError(f"{out / 'driver.npz'} already exists (pass --force to replace it)")
    preset = args.preset or "default"
    config = joint_preset(preset)
    driver_overrides = {k: v for k, v in (("num_updates", args.updates), ("num_envs", args.envs)) if v is not None}
    try:
        config = dataclasses.replace(config, driver=dataclasses.replace(config.driver, **driver_overrides))
    except ValueError as err:
        raise UsageError(str(err)) from None
    if config.driver.num_updates < 1:
        raise UsageError("--updates must be >= 1 for joint training")
    driver_stem = _stem(args.driver, "--driver")
    pit_stem = _stem(args.pit, "--pit")
    out.mkdir(parents=True, exist_ok=True)
    return train_joint(config, out, seed=args.seed, driver_stem=driver_stem, pit_stem=pit_stem, quiet=args.json,
                       preset=preset)


def _warm_start(driver_stem, pit_stem, config):
    """(driver params {"actor"} or None, pit params or None) from exports; shapes are checked by widen_inputs."""
    from jaxrace.hierarchy_cli import load_pit
    from jaxrace.race_cli import load_driver

    driver_params = pit_params = None
    if driver_stem is not None:
        actor, params, meta = load_driver(driver_stem)
        if (actor.encoder, actor.hidden) != (config.driver.encoder, config.driver.hidden):
            raise UsageError(f"--driver {driver_stem}: a {actor.encoder} encoder with {actor.hidden} LSTM units; "
                             f"the joint config has {config.driver.encoder} / {config.driver.hidden}")
        if meta["env"]["frame_size"] != config.driver.frame_size:
            raise UsageError(f"--driver {driver_stem}: frames of {meta['env']['frame_size']} px, the joint config "
                             f"renders {config.driver.frame_size}")
        driver_params = {"actor": params}
    if pit_stem is not None:
        network, params, meta = load_pit(pit_stem)
        if tuple(network.hidden) != tuple(config.pit_hidden):
            raise UsageError(f"--pit {pit_stem}: hidden {list(network.hidden)}, the joint config has "
                             f"{list(config.pit_hidden)}")
        pit_params = params
    return driver_params, pit_params


def train_joint(config, out: Path, *, seed: int = 0, driver_stem=None, pit_stem=None, quiet: bool = False,
                preset: str = "default") -> dict:
    import jax
    import numpy as np
    from tqdm import tqdm

    from jaxrace import export, joint
    from jaxrace.driver_cli import _stop_on_ctrl_c, driver_metadata

    start = time.perf_counter()
    trainer = joint.JointTrainer(config)
    env_params = trainer.env_params()
    profiles = trainer.profiles(env_params)
    driver_params, pit_params = _warm_start(driver_stem, pit_stem, config)
    runner = trainer.init(jax.random.PRNGKey(seed), env_params, driver_params, pit_params)
    chunk = trainer.make_chunk()
    t0 = time.perf_counter()
    compiled = chunk.lower(runner, env_params, profiles, 0).compile()
    compile_s = time.perf_counter() - t0
    cfg = config.driver
    n_chunks = -(-cfg.num_updates // cfg.updates_per_chunk)
    per_update = cfg.num_envs * cfg.num_steps
    metrics_path = out / "metrics.jsonl"
    metrics_path.write_text("")
    history, chunk_s = [], 0.0
    bar = tqdm(total=n_chunks * cfg.updates_per_chunk, desc="train joint", unit="update", file=sys.stderr,
               disable=quiet)
    with _stop_on_ctrl_c() as stop:
        for index in range(n_chunks):
            t0 = time.perf_counter()
            runner, metrics = compiled(runner, env_params, profiles, index)
            sums = {k: float(np.asarray(metrics[k]).sum()) for k in
                    ("pit_decisions", "pit_dnfs", "pit_stops", "laps", "episodes")}
            metrics = {k: _mean(v) for k, v in metrics.items()}  # blocks
            wall = time.perf_counter() - t0
            chunk_s += wall
            done = (index + 1) * cfg.updates_per_chunk
            row = {"update": done, "decisions": done * per_update,
                   "decisions_per_s": cfg.updates_per_chunk * per_update / wall, **metrics,
                   **{f"{k}_sum": v for k, v in sums.items()}}
            history.append(row)
            with metrics_path.open("a") as handle:
                handle.write(json.dumps(row) + "\n")
            bar.update(cfg.updates_per_chunk)
            bar.set_postfix(sps=f"{row['decisions_per_s']:.0f}", lap_s=f"{row['lap_time']:.1f}",
                            calls=f"{sums['pit_decisions']:.0f}", stops=f"{sums['pit_stops']:.0f}",
                            crash=f"{row['crash_rate']:.2f}")
            if stop["asked"]:
                raise KeyboardInterrupt
    bar.close()
    if not (joint.leaves_finite(runner.train_state.params) and joint.leaves_finite(runner.side.train_state.params)):
        raise RuntimeError("joint training produced non-finite parameters")
    to_numpy = lambda tree: jax.tree_util.tree_map(np.asarray, tree)  # noqa: E731
    warm = {"driver": None if driver_stem is None else str(driver_stem) + ".npz",
            "pit": None if pit_stem is None else str(pit_stem) + ".npz"}
    driver_meta = {**driver_metadata(cfg, seed), "trained": "joint", "warm_start": warm,
                   "joint_config": export.config_to_dict(config)}
    export.save_params(out / "driver", to_numpy(runner.train_state.params["actor"]), driver_meta, force=True)
    pit_meta = {"layer": "pit", "trained": "joint", "warm_start": warm, "seed": seed,
                "network": {"class": "PitMLP", "hidden": list(config.pit_hidden), "obs_dim": joint.PIT_OBS_DIM,
                            "n_actions": 2, "activation": "leaky_relu"},
                "config": export.config_to_dict(config)}
    export.save_params(out / "pit", to_numpy(runner.side.train_state.params), pit_meta, force=True)
    report = {
        "layer": "joint", "preset": preset, "seed": seed, "warm_start": warm,
        "updates": n_chunks * cfg.updates_per_chunk,
        "decisions": n_chunks * cfg.updates_per_chunk * per_update,
        "compile_s": compile_s, "train_s": chunk_s, "wall_s": time.perf_counter() - start,
        "decisions_per_s": n_chunks * cfg.updates_per_chunk * per_update / max(chunk_s, 1e-9),
        "strategist_calls": sum(r["pit_decisions_sum"] for r in history),
        "pit_stops": sum(r["pit_stops_sum"] for r in history),
        "dnfs": sum(r["pit_dnfs_sum"] for r in history),
        "out": {"driver": str(out / "driver.npz"), "pit": str(out / "pit.npz"), "metrics": str(metrics_path)},
        "final": history[-1],
    }
    export.atomic_write_text(out / "train.json", json.dumps(report, indent=2, default=float) + "\n")
    if not quiet:
        print(f"joint: {report['updates']} updates, {report['decisions_per_s']:,.0f} decisions/s "
              f"(compile {compile_s:.0f} s); {report['strategist_calls']:.0f} strategist calls, "
              f"{report['pit_stops']:.0f} stops, {report['dnfs']:.0f} DNFs; exports in {out}")
    return report
