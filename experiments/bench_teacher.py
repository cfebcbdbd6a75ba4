"""The scripted expert as a teacher: its flying laps on held-out tracks, following the centreline (today's
teacher) or a racing line (the exact minimum-curvature or minimum-time line of jaxrace.sim.reference, with the
expert's own forward-backward profile on it), at a few grip margins, against the physical limit.

    .venv/bin/python experiments/bench_teacher.py [--seeds 1000-1019] [--margins 0.92,0.96,1.0] [--json]

A flying lap starts 150 m before the line, on the line followed at its speed there, at full tank and fresh tyres
(jaxrace.sim.lap_timing.flying_lap); the
limit is the min-curvature line's, timed at the same start levels. "completed" counts laps that reached the
line without crashing within the step budget.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.race.evaluate import held_out_track
from jaxrace.sim import expert, lap_timing, reference
from jaxrace.sim.env import EnvConfig, RaceEnv


def parse_seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1000-1019")
    parser.add_argument("--margins", default="0.92,0.96,1.0", help="share of the grip the expert's profile uses")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    seeds, margins = parse_seeds(args.seeds), [float(m) for m in args.margins.split(",")]

    env = RaceEnv(EnvConfig(num_cars=1, frame_size=0))
    params = env.default_params()
    tracks = jax.jit(jax.vmap(lambda s: held_out_track(s, env.config.track)))(jnp.asarray(seeds))

    start = time.perf_counter()
    limits, lines = jax.jit(jax.vmap(lambda t: reference.limit_lines(t, params)))(tracks)
    jax.block_until_ready(lines)
    line_s = time.perf_counter() - start

    def lap(track, offsets, margin, use_line):
        centre = expert.speed_profile(track, params, margin=margin)
        line = expert.racing_line(track, params, offsets, margin=margin)
        placed = lap_timing.place_before_line(env, track, params, line=line if use_line else None)
        profile = line if use_line else centre
        placed = (placed[0], profile)
        out = lap_timing.flying_lap(env, params, track, 1.0, 1.0, placed=placed)
        return out["lap_time"], out["completed"]

    runs = {}
    for margin in margins:
        for name in ("centreline", "min_curvature", "min_time"):
            offsets = jnp.zeros_like(lines["min_curvature"]) if name == "centreline" else lines[name]
            fn = jax.jit(jax.vmap(lambda t, o, m=margin, n=name: lap(t, o, m, n != "centreline")))
            t, ok = (np.asarray(x) for x in fn(tracks, offsets))
            runs[f"{name}@{margin:g}"] = {"lap_time_s": t.round(3).tolist(), "completed": ok.astype(bool).tolist()}

    limit = np.asarray(limits["min_curvature"])
    centre_limit = np.asarray(limits["centreline"])
    print(f"expert flying laps on tracks {seeds[0]}-{seeds[-1]} ({len(seeds)}), full tank, fresh tyres; "
          f"limit = exact min-curvature line (mean {limit.mean():.3f} s; centreline limit {centre_limit.mean():.3f} s)"
          f"; lines solved in {line_s:.1f} s")
    print(f"  {'line @ grip margin':<24}{'completed':>10}{'mean lap s':>12}{'/ limit':>9}{'/ centre limit':>16}")
    summary = {}
    for key, run in runs.items():
        t, ok = np.asarray(run["lap_time_s"]), np.asarray(run["completed"])
        mean = float(t[ok].mean()) if ok.any() else float("nan")
        ratio = float(np.mean(t[ok] / limit[ok])) if ok.any() else float("nan")
        centre_ratio = float(np.mean(t[ok] / centre_limit[ok])) if ok.any() else float("nan")
        summary[key] = {"completed": int(ok.sum()), "mean_lap_time_s": mean, "ratio_to_limit": ratio,
                        "ratio_to_centreline_limit": centre_ratio}
        print(f"  {key:<24}{int(ok.sum()):>6}/{len(seeds):<3}{mean:12.3f}{ratio:9.3f}{centre_ratio:16.3f}")
    if args.json:
        print(json.dumps({"seeds": seeds, "limit_s": limit.tolist(), "runs": runs, "summary": summary}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
