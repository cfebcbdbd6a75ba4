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


def export_stem(text: str, flag: str) -> Path:
    """The stem of an export named as STEM, STEM.npz or STEM.json; both files must exist."""
    path = Path(text)
    stem = path.with_suffix("") if path.suffix in (".npz", ".json") else path
    if not stem.with_suffix(".npz").is_file():
        raise UsageError(f"{flag}: no file {stem.with_suffix('.npz')}")
    if not stem.with_suffix(".json").is_file():
        raise UsageError(f"{flag}: no metadata file {stem.with_suffix('.json')} beside the .npz")
    return stem


def run_race(args) -> dict:
    """`jaxrace race`: with --pit, the hierarchical race report; without, the driver alone against the limit."""
    if args.seed is not None and args.seeds is not None:
        raise UsageError("give --seed S or --seeds A-B, not both")
    hierarchical = args.pit is not None
    text = args.seeds if args.seeds is not None else (str(args.seed) if args.seed is not None else
                                                      ("1000" if hierarchical else "1000-1019"))
    seeds = parse_seeds(text)
    laps = args.laps if args.laps is not None else (10 if hierarchical else 3)
    driver = export_stem(args.driver, "--driver")
    if args.cars != 1 and not hierarchical:
        raise UsageError("--cars needs --pit (a multi-car race is a hierarchical race)")
    if not 1 <= args.cars <= 4:
        raise UsageError(f"--cars must be 1 to 4, got {args.cars}")
    if args.cars > 1 and len(seeds) != 1:
        raise UsageError("--cars races one track: give --seed S")
    if args.cars > 1 and getattr(args, "versus", None):
        raise UsageError("--versus belongs to the single-car report, not to a grid race (--cars)")
    if not hierarchical:
        for flag in ("human", "out", "gif", "table", "versus"):
            if getattr(args, flag, None):
                raise UsageError(f"--{flag} needs --pit (it belongs to the hierarchical race report)")
        return race_seeds(driver, seeds, laps=laps, quiet=args.json)
    from jaxrace import hierarchy_cli

    return hierarchy_cli.race_report(args, driver, export_stem(args.pit, "--pit"), seeds, laps)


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
    extra = int(net.get("extra_inputs", 0))
    actor = DriverActor(encoder=net["encoder"], hidden=net["hidden"], extra_inputs=extra)
    size = meta["env"]["frame_size"]
    template = actor.init(jax.random.PRNGKey(0), ResetLSTM.initial_carry(1, net["hidden"]),
                          jnp.zeros((1, 1, size, size, 3), jnp.uint8), jnp.zeros((1, 1), bool),
                          jnp.zeros((1, 1, extra)))
    try:
        params, meta = export.load_params(stem, template=template)
    except export.ExportError as err:
        raise UsageError(str(err)) from None
    return actor, params, meta


def saved_track_config(meta: dict):
    """The TrackConfig a driver was trained on (its metadata), so it races tracks of the same kind."""
    from jaxrace.sim.track import TrackConfig

    # JSON turned the config's tuples into lists: back to tuples, so the static config stays hashable
    saved = meta.get("config", {}).get("track", {})
    return TrackConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()})


def race_seeds(stem, seeds: list[int], laps: int = 3, quiet: bool = False) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxrace import evaluate
    from jaxrace.sim.env import EnvConfig, RaceEnv

    actor, params, meta = load_driver(Path(stem))
    env_meta = meta["env"]
    track_cfg = saved_track_config(meta)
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
