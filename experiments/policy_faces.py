"""A pretrained driver through `jaxrace.policies.load`, raced on the functional env (`Race-v0`) and on the Gymnasium
env (`JaxRace-v0`), beside `jaxrace race --driver` (race.evaluate.race_export) on the same held-out tracks.

    .venv/bin/python experiments/policy_faces.py --policy racing --seeds 1000-1019 --laps 3

Each face races every track from the grid with the greedy policy, `laps` laps; the table gives laps completed and
the mean lap time per face, and the largest per-lap difference to the race runner's.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np


def functional(policy, tracks, laps: int, decisions: int) -> np.ndarray:
    """(tracks, laps) lap times on Race-v0 (0: not completed), all tracks in one vmapped scan."""
    import jaxrace

    env, params = jaxrace.make(policy.env_id, **policy.env_overrides, num_laps=laps, pool_size=1)

    def race(track):
        obs, state = env.state_on_track(jax.random.PRNGKey(0), track, params)

        def decide(carry, key):
            obs, state, memory, over, times = carry
            memory, action = policy.act(memory, obs[None])
            obs, state, _, terminated, info = env.step_env(key, state, action[0], params)
            k = info["lap"] - 1
            new = info["lap_completed"] & ~over
            times = jnp.where(new & (jnp.arange(laps) == k), info["lap_time"], times)
            return (obs, state, memory, over | terminated, times), None

        init = (obs, state, policy.init_carry(1), jnp.zeros((), bool), jnp.zeros((laps,)))
        (_, _, _, _, times), _ = jax.lax.scan(decide, init, jax.random.split(jax.random.PRNGKey(1), decisions))
        return times

    return np.asarray(jax.jit(jax.vmap(race))(tracks))


def gymnasium_face(policy, tracks, laps: int, decisions: int) -> np.ndarray:
    import gymnasium

    import jaxrace.gym  # noqa: F401  (registers JaxRace-v0)

    act = jax.jit(policy.act)
    count = np.shape(tracks.length)[0]
    out = np.zeros((count, laps))
    for i in range(count):
        track = jax.tree_util.tree_map(lambda x, i=i: x[i], tracks)
        env = gymnasium.make("JaxRace-v0", **policy.env_overrides, num_laps=laps, tracks=track)
        obs, info = env.reset(seed=0)
        memory, done = policy.init_carry(1), 0
        for _ in range(decisions):
            memory, action = act(memory, obs[None])
            obs, _, terminated, truncated, info = env.step(np.asarray(action[0]))
            if info["lap"] > done:
                out[i, done] = info["lap_time"]
                done = info["lap"]
            if terminated or truncated:
                break
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="racing", help="a curated name or an export's path")
    parser.add_argument("--seeds", default="1000-1019", help="held-out track seeds, A-B")
    parser.add_argument("--laps", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from jaxrace import policies
    from jaxrace.race.evaluate import held_out_tracks, race_export
    from jaxrace.sim.track import TrackConfig

    lo, hi = (int(x) for x in args.seeds.split("-"))
    seeds = list(range(lo, hi + 1))
    policy = policies.load(args.policy)
    tracks = held_out_tracks(seeds, policy.env_overrides.get("track", TrackConfig()))
    decisions = int(args.laps * 3 * 60.0 / (0.02 * policy.env_overrides["action_repeat"]))
    stem = policy.source if policy.source.endswith(".npz") else str(policies.pretrained_dir() /
                                                                     policies.CURATED[args.policy][0])
    timings, faces = {}, {}
    t0 = time.perf_counter()
    runner = race_export(stem.removesuffix(".npz"), seeds, laps=args.laps)["per_track"]
    timings["jaxrace race"] = time.perf_counter() - t0
    faces["jaxrace race"] = np.array([row + [0.0] * (args.laps - len(row)) for row in runner["lap_times_s"]])
    for name, face in (("Race-v0", functional), ("JaxRace-v0", gymnasium_face)):
        t0 = time.perf_counter()
        faces[name] = face(policy, tracks, args.laps, decisions)
        timings[name] = time.perf_counter() - t0
    reference = faces["jaxrace race"]
    print(f"{args.policy} on held-out tracks {args.seeds} x {args.laps} laps, greedy, from the grid")
    print("  face           laps completed  mean lap (s)  max |lap - runner's| / runner's  wall (s)")
    result = {}
    for name, times in faces.items():
        done = times > 0
        both = done & (reference > 0)
        diff = float(np.max(np.abs(times[both] - reference[both]) / reference[both])) if both.any() else None
        result[name] = {"laps_completed": int(done.sum()), "laps": int(times.size),
                        "mean_lap_s": float(times[done].mean()) if done.any() else None,
                        "max_rel_diff": diff, "wall_s": timings[name]}
        print(f"  {name:<13} {int(done.sum()):>5} / {times.size:<8} {result[name]['mean_lap_s']:>12.3f}"
              f"  {100 * (diff or 0):>30.2f} %  {timings[name]:>8.0f}")
    if args.json:
        print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
