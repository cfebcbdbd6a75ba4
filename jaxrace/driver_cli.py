"""`jaxrace train driver`: the host loop around the driver's compiled chunks.

Per chunk: one call of a compiled program (K updates), then a progress-bar update, one line appended to
`metrics.jsonl`, and a checkpoint (`checkpoint.npz` + `.json`, the actor and critic, replaced each chunk).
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


def driver_preset(name: str):
    """default: what `make train` runs (~40 min on 2 cores); small: a few minutes; tiny: seconds (tests)."""
    from jaxrace.train import DriverConfig
    from jaxrace.ppo import PPOConfig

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
    if not args.force and (out / "driver.npz").exists():
        raise UsageError(f"{out / 'driver.npz'} already exists (pass --force to replace it)")
    config = driver_preset(args.preset)
    overrides = {k: v for k, v in (("num_updates", args.updates), ("imitation_updates", args.imitation_updates),
                                   ("num_envs", args.envs)) if v is not None}
    try:
        config = dataclasses.replace(config, **overrides)
    except ValueError as err:
        raise UsageError(str(err)) from None
    out.mkdir(parents=True, exist_ok=True)
    return train_driver(config, out, seed=args.seed, devices=args.devices, eval_seeds=args.eval_seeds,
                        quiet=args.json)


def _host_devices(wanted: int):
    import jax

    return jax.devices("cpu")[: max(1, wanted)]


def train_driver(config, out: Path, seed: int = 0, devices: int = 2, eval_seeds=range(1000, 1020),
                 quiet: bool = False) -> dict:
    import jax
    import numpy as np
    from tqdm import tqdm

    from jaxrace import export, train
    from jaxrace import viz

    start = time.perf_counter()
    trainer = train.make_trainer(config)
    env_params = trainer.env_params()
    profiles = trainer.profiles(env_params)
    mesh_devices = _host_devices(devices)
    if config.num_envs % len(mesh_devices):
        mesh_devices = mesh_devices[:1]
    runner = trainer.init(jax.random.PRNGKey(seed), env_params)
    runner = train.shard_runner(runner, mesh_devices)
    phases = [("imitation", config.imitation_updates, True), ("ppo", config.num_updates, False)]
    metrics_path = out / "metrics.jsonl"
    metrics_path.write_text("")
    history = []
    decisions_per_update = config.num_envs * config.num_steps
    compile_s = 0.0
    total = sum(n for _, n, _ in phases)
    bar = tqdm(total=total, desc="train driver", unit="update", file=sys.stderr, disable=quiet)
    done_updates = 0
    for phase, n_updates, imitation in phases:
        if n_updates == 0:
            continue
        runner = trainer.with_optimizer(runner, imitation=imitation)
        chunk = trainer.make_chunk(imitation=imitation)
        t0 = time.perf_counter()
        compiled = chunk.lower(runner, env_params, profiles, 0).compile()
        compile_s += time.perf_counter() - t0
        n_chunks = -(-n_updates // config.updates_per_chunk)
        for index in range(n_chunks):
            t0 = time.perf_counter()
            runner, metrics = compiled(runner, env_params, profiles, index)
            metrics = jax.tree_util.tree_map(lambda x: np.asarray(x).mean(), metrics)  # blocks
            wall = time.perf_counter() - t0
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
            bar.update(config.updates_per_chunk)
            bar.set_postfix(phase=phase, sps=f"{row['decisions_per_s']:.0f}", ret=f"{row['episode_return']:.1f}",
                            laps=f"{row['laps']:.0f}", lap_s=f"{row['lap_time']:.1f}", crash=f"{row['crash_rate']:.2f}")
    bar.close()
    train_s = time.perf_counter() - start - compile_s
    actor_params = jax.tree_util.tree_map(np.asarray, runner.train_state.params["actor"])
    metadata = driver_metadata(config, seed)
    npz, meta = export.save_params(out / "driver", actor_params, metadata, force=True)
    viz.write_training_curve(out / "curve.png", history)
    report = {
        "out": {"params": str(npz), "metadata": str(meta), "metrics": str(metrics_path),
                "curve": str(out / "curve.png")},
        "updates": done_updates,
        "decisions": done_updates * decisions_per_update,
        "action_repeat": config.action_repeat,
        "devices": len(mesh_devices),
        "compile_s": compile_s,
        "train_s": train_s,
        "decisions_per_s": done_updates * decisions_per_update / max(train_s, 1e-9),
        "final": history[-1] if history else None,
    }
    if eval_seeds:
        from jaxrace.race_cli import race_seeds

        report["race"] = race_seeds(out / "driver", list(eval_seeds), laps=3, quiet=quiet)
        (out / "race.json").write_text(json.dumps(report["race"], indent=1) + "\n")
    (out / "train.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    return report


def driver_metadata(config, seed: int) -> dict:
    from jaxrace import export

    return {
        "layer": "driver",
        "network": {"class": "DriverActor", "encoder": config.encoder, "hidden": config.hidden},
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
