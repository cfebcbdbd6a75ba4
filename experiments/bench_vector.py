"""Vector-env throughput: raw `JaxRaceVectorEnv` steps/s over batch sizes, then SB3 PPO CnnPolicy on the jaxrace
vector env beside SB3 PPO CnnPolicy on gymnasium's CarRacing-v3, measured side by side in one run.

    .venv/bin/python experiments/bench_vector.py                      # N = 1, 16, 64, 256; SB3 16 vs 8 envs
    .venv/bin/python experiments/bench_vector.py --quick --torch-threads 1   # smoke run, tiny sizes

Raw: actions made on the host each step (as a Python training loop would), timed after a warm-up (compile),
median of several repeats, one physics step per env step (action_repeat 1: the most resets per step). Two
policies side by side: random actions, which end almost no episode, and constant throttle straight ahead, which
crashes at the first corner, so that many steps reset some env (a reset draws a track from the env's pool).
SB3: the
CarRacing setup of experiments/bench_train.py (64x64 grey frames, frame skip 2, 2 stacked, DummyVecEnv of 8)
and the same PPO settings for both; each side warms up with one `learn`, then a second `learn` is timed without
resetting the envs, and the time spent inside the env's `step_wait` gives the env's share of SB3's time.
Needs the `bench` extra (stable-baselines3, box2d, pygame); without it only the raw figures are measured.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

FULL = dict(sizes=(1, 16, 64, 256), repeats=5, steps=50, sb3_envs=16, car_envs=8, n_steps=128, batch_size=128,
            epochs=4, sb3_steps=4096, texture_size=1024)
QUICK = dict(sizes=(1, 4), repeats=2, steps=5, sb3_envs=2, car_envs=2, n_steps=16, batch_size=32, epochs=1,
             sb3_steps=32, texture_size=512)


POLICIES = ("random", "crash")
CRASH = np.array([0.0, 1.0, 0.0, 0.0], np.float32)  # full throttle, straight ahead: off at the first corner


def raw_vector(sizes, repeats, steps, texture_size, policy: str = "random") -> list[dict]:
    from jaxrace.gym_vector import JaxRaceVectorEnv

    rows = []
    for n in sizes:
        env = JaxRaceVectorEnv(n, texture_size=texture_size, action_repeat=1)
        low, high = env.single_action_space.low, env.single_action_space.high
        rng = np.random.default_rng(0)

        def act(n=n, rng=rng, low=low, high=high):
            if policy == "crash":
                return np.tile(CRASH, (n, 1))
            return rng.uniform(low, high, (n, 4)).astype(np.float32)

        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(3):  # the first step compiles
            env.step(act())
        warmup_s = time.perf_counter() - t0
        times, ends, resetting = [], 0, 0
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(steps):
                _, _, terminated, truncated, _ = env.step(act())
                done = terminated | truncated
                ends += int(done.sum())
                resetting += bool(done.any())
            times.append(time.perf_counter() - t0)
        env.close()
        rows.append({"num_envs": n, "policy": policy, "steps_per_s": n * steps / statistics.median(times),
                     "episode_ends": ends, "steps_with_a_reset": resetting, "timed_steps": steps * repeats,
                     "warmup_s": warmup_s})
    return rows


def _timed_step_wait(venv) -> list[float]:
    """Accumulate the wall time spent inside `venv.step_wait` (the env's own work, as SB3 calls it)."""
    spent, inner = [0.0], venv.step_wait

    def step_wait():
        t0 = time.perf_counter()
        try:
            return inner()
        finally:
            spent[0] += time.perf_counter() - t0

    venv.step_wait = step_wait
    return spent


def _ppo_steps_per_s(venv, inner, spec) -> dict:
    from stable_baselines3 import PPO

    model = PPO("CnnPolicy", venv, n_steps=spec["n_steps"], batch_size=spec["batch_size"], n_epochs=spec["epochs"],
                device="cpu", verbose=0, seed=0)
    model.learn(total_timesteps=spec["sb3_steps"])  # warm-up: compiles jaxrace's step, fills caches
    spent = _timed_step_wait(inner)
    before = model.num_timesteps
    t0 = time.perf_counter()
    model.learn(total_timesteps=spec["sb3_steps"], reset_num_timesteps=False)
    total = time.perf_counter() - t0
    steps = model.num_timesteps - before
    venv.close()
    return {"num_envs": venv.num_envs, "steps": steps, "steps_per_s": steps / total, "env_share": spent[0] / total,
            "env_steps_per_s": steps / spent[0]}


def sb3_jaxrace(spec) -> dict:
    from stable_baselines3.common.vec_env import VecMonitor

    from jaxrace.gym_vector import JaxRaceSB3VecEnv

    inner = JaxRaceSB3VecEnv(num_envs=spec["sb3_envs"], texture_size=spec["texture_size"])
    inner.seed(0)
    return _ppo_steps_per_s(VecMonitor(inner), inner, spec)


def sb3_carracing(spec) -> dict:
    """CarRacing-v3 exactly as experiments/bench_train.py wraps it."""
    import gymnasium as gym
    from gymnasium.wrappers import GrayscaleObservation, MaxAndSkipObservation, TransformObservation
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecFrameStack

    rows = (np.arange(64) * 96) // 64  # nearest-neighbour 96 -> 64 (gymnasium's resize needs opencv)

    def wrap(env):
        env = GrayscaleObservation(MaxAndSkipObservation(env, skip=2), keep_dim=True)
        space = gym.spaces.Box(0, 255, (64, 64, 1), np.uint8)
        return TransformObservation(env, lambda obs: obs[rows][:, rows], space)

    inner = make_vec_env("CarRacing-v3", n_envs=spec["car_envs"], wrapper_class=wrap, seed=0)
    return _ppo_steps_per_s(VecFrameStack(inner, n_stack=2), inner, spec)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny batch sizes and step counts")
    parser.add_argument("--sizes", help="comma-separated raw batch sizes (default 1,16,64,256)")
    parser.add_argument("--repeats", type=int, help="timed repeats per size, median taken (default 5)")
    parser.add_argument("--steps", type=int, help="timed steps per repeat (default 50)")
    parser.add_argument("--sb3-steps", type=int, help="timed SB3 PPO steps per env kind (default 4096)")
    parser.add_argument("--torch-threads", type=int, help="torch.set_num_threads (default: torch's own)")
    parser.add_argument("--no-sb3", action="store_true", help="raw vector-env figures only")
    parser.add_argument("--json", action="store_true", help="also print the results as one JSON line")
    args = parser.parse_args(argv)
    spec = dict(QUICK if args.quick else FULL)
    if args.sizes:
        spec["sizes"] = tuple(int(n) for n in args.sizes.split(","))
    spec.update({k: v for k, v in (("repeats", args.repeats), ("sb3_steps", args.sb3_steps), ("steps", args.steps))
                 if v is not None})

    raw = {policy: raw_vector(spec["sizes"], spec["repeats"], spec["steps"], spec["texture_size"], policy)
           for policy in POLICIES}
    sb3 = {}
    if not args.no_sb3:
        try:
            import torch

            if args.torch_threads:
                torch.set_num_threads(args.torch_threads)
            sb3["torch_threads"] = torch.get_num_threads()
            sb3["jaxrace"] = sb3_jaxrace(spec)
            sb3["carracing"] = sb3_carracing(spec)
        except ImportError as err:
            print(f"SB3 figures skipped ({err}): pip install -e '.[bench]'", file=sys.stderr)

    print(f"raw JaxRaceVectorEnv: 64x64 frames, texture {spec['texture_size']}, actions from the host, "
          f"median of {spec['repeats']} x {spec['steps']} steps, auto-resets included")
    print("  envs  policy    steps/s  per env/s  episode ends  steps with a reset  crash / random")
    for random_row, crash_row in zip(raw["random"], raw["crash"]):
        for r in (random_row, crash_row):
            ratio = f"{crash_row['steps_per_s'] / random_row['steps_per_s']:.2f}x" if r is crash_row else ""
            print(f"  {r['num_envs']:>4}  {r['policy']:<7} {r['steps_per_s']:>9,.0f}  "
                  f"{r['steps_per_s'] / r['num_envs']:>9,.0f}  {r['episode_ends']:>12}  "
                  f"{r['steps_with_a_reset']:>10} of {r['timed_steps']:<5}  {ratio:>14}")
    if "carracing" in sb3:
        jr, cr = sb3["jaxrace"], sb3["carracing"]
        print(f"SB3 PPO CnnPolicy (n_steps {spec['n_steps']}, batch {spec['batch_size']}, {spec['epochs']} epochs, "
              f"torch threads {sb3['torch_threads']}), {jr['steps']} timed steps each")
        print("  env                                  envs  steps/s  env share  env-only steps/s")
        for name, r in (("jaxrace JaxRaceSB3VecEnv (RGB 64x64)", jr), ("CarRacing-v3 (grey 64x64 x2, skip 2)", cr)):
            print(f"  {name:<36} {r['num_envs']:>4}  {r['steps_per_s']:>7,.0f}  {r['env_share']:>9.0%}"
                  f"  {r['env_steps_per_s']:>16,.0f}")
        print(f"  ratios jaxrace / CarRacing: SB3 PPO {jr['steps_per_s'] / cr['steps_per_s']:.2f}x, "
              f"env inside SB3 {jr['env_steps_per_s'] / cr['env_steps_per_s']:.2f}x "
              f"(a CarRacing step is 2 frames of 50 Hz, a jaxrace step 1)")
    result = {"spec": spec, "raw": raw, "sb3": sb3}
    if args.json:
        print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
