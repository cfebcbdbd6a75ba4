"""`jaxrace race`: race an exported driver on held-out track seeds and compare with the physical limit."""

from __future__ import annotations

import sys
from pathlib import Path

from jaxrace.cli import UsageError


def parse_seeds(text: str) -> list[int]:
    """'1000-1019' or '3,5,8' (or a mix: '1,4-6')."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                lo, hi = part.split("-", 1)
                lo, hi = int(lo), int(hi)
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            elif part.strip():
                seeds.append(int(part))
    except ValueError:
        raise UsageError(f"--seeds must look like 1000-1019 or 3,5,8, got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise UsageError(f"--seeds must name at least one seed >= 0, got {text!r}")
    return seeds


def run_race(args) -> dict:
    seeds = parse_seeds(args.seeds)
    path = Path(args.driver)
    stem = path.with_suffix("") if path.suffix in (".npz", ".json") else path
    if not stem.with_suffix(".npz").is_file():
        raise UsageError(f"--driver: no file {stem.with_suffix('.npz')}")
    return race_seeds(stem, seeds, laps=args.laps, quiet=args.json)


def load_driver(stem: Path):
    """(DriverActor, params, metadata) from an export written by `jaxrace train driver`."""
    import jax
    import jax.numpy as jnp

    from jaxrace import export
    from jaxrace.networks import DriverActor, ResetLSTM

    meta = export.load_metadata(stem)
    if meta.get("layer") != "driver":
        raise UsageError(f"{stem}.json is not a driver export (layer {meta.get('layer')!r})")
    net = meta["network"]
    actor = DriverActor(encoder=net["encoder"], hidden=net["hidden"])
    size = meta["env"]["frame_size"]
    template = actor.init(jax.random.PRNGKey(0), ResetLSTM.initial_carry(1, net["hidden"]),
                          jnp.zeros((1, 1, size, size, 3), jnp.uint8), jnp.zeros((1, 1), bool))
    try:
        params, meta = export.load_params(stem, template=template)
    except export.ExportError as err:
        raise UsageError(str(err)) from None
    return actor, params, meta


def race_seeds(stem, seeds: list[int], laps: int = 3, quiet: bool = False) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxrace import evaluate
    from jaxrace.sim.env import EnvConfig, RaceEnv
    from jaxrace.sim.track import TrackConfig

    actor, params, meta = load_driver(Path(stem))
    env_meta = meta["env"]
    # JSON turned the config's tuples into lists: back to tuples, so the static config stays hashable
    saved = meta.get("config", {}).get("track", {})
    track_fields = {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}
    track_cfg = TrackConfig(**track_fields)
    env = RaceEnv(EnvConfig(num_cars=1, track=track_cfg, frame_size=env_meta["frame_size"],
                            view_metres=env_meta["view_metres"]))
    env_params = env.default_params()
    repeat = env_meta["action_repeat"]
    # generous: 3x the limit-pace decisions for the race, so a slow but clean driver is not cut off
    max_decisions = int(laps * 3 * 60.0 / (env_params.race.dt * repeat))

    def one(actor_params, seed):
        track = evaluate.held_out_track(seed, track_cfg)
        return evaluate.race_driver(env, actor, actor_params, env_params, track, laps=laps, action_repeat=repeat,
                                    max_decisions=max_decisions)

    # params as an argument, not a closure: no 6 MB constants in the program, and one compiled program (and
    # persistent-cache entry) serves every driver of the same architecture
    report = jax.jit(jax.vmap(one, in_axes=(None, 0)))(params, jnp.asarray(seeds))
    summary = evaluate.summarise(report, laps) | {"seeds": [seeds[0], seeds[-1]] if len(seeds) > 1 else seeds,
                                                  "driver": str(stem) + ".npz"}
    if not quiet:
        ratio = summary["lap_time_ratio"]
        print(f"race: {summary['tracks']} held-out tracks x {laps} laps, driver {summary['driver']}", file=sys.stdout)
        print(f"  laps completed {100 * summary['completion_rate']:.1f} %  ({summary['crashes']} crashes)")
        mean = summary["mean_lap_time_s"]
        print(f"  mean lap {mean:.2f} s" if mean else "  no lap completed",
              f"| limit (min-curvature) {summary['limit_lap_time_s']:.2f} s"
              + (f" | ratio {ratio:.3f}" if ratio else ""))
    return summary
