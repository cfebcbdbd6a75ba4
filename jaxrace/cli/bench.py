"""Throughput benchmarks behind `jaxrace bench ...` (printing lives here, not in the simulation)."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

import jax
import jax.numpy as jnp

from jaxrace.cli.args import UsageError


def parse_batches(text: str) -> list[int]:
    try:
        batches = [int(b) for b in text.split(",") if b.strip()]
    except ValueError:
        raise UsageError(f"--batches must be comma-separated integers, got {text!r}") from None
    if not batches or any(b < 1 for b in batches):
        raise UsageError(f"--batches must be positive integers, got {text!r}")
    return batches


def make_rollout(env, params, batch: int, steps: int, sharding=None):
    """A jitted function running `steps` vmapped env steps (random actions, auto-reset) over `batch` envs.

    With `sharding` (a NamedSharding over the batch axis) the env batch is split across devices; everything
    per env stays on its device and the track pool in `params` is replicated.
    """
    from jaxrace.sim.wrappers import AutoReset

    wrapped = AutoReset(env)
    n = env.num_cars
    shard = (lambda x: x) if sharding is None else (
        lambda tree: jax.tree_util.tree_map(lambda x: jax.lax.with_sharding_constraint(x, sharding), tree))

    def rollout(key, states):
        def body(carry, _):
            key, states, _ = carry
            key, k_act, k_step = jax.random.split(key, 3)
            # Random but drivable actions: mostly throttle, some steering noise, no pit requests.
            u = jax.random.uniform(k_act, (batch, n, 4))
            action = jnp.stack([u[..., 0] * 2 - 1, 0.3 + 0.7 * u[..., 1], 0.2 * u[..., 2], 0 * u[..., 3]], axis=-1)
            keys = jax.random.split(k_step, batch)
            obs, states, reward, done, _ = jax.vmap(wrapped.step, (0, 0, 0, None))(
                keys, shard(states), shard(action), params)
            # The last frames ride in the carry, as a rollout buffer would keep them: the renderer is not
            # dead code, and no reduction over the frames is timed.
            return (key, shard(states), obs.frame), reward.sum()

        frames = None
        if env.config.frame_size:
            f = env.config.frame_size
            frames = jnp.zeros((batch, n, f, f, 3), jnp.uint8)
        (key, states, frames), rewards = jax.lax.scan(body, (key, states, frames), None, steps)
        return states, (rewards.sum(), frames)  # frames returned, so the scan cannot drop them

    def init(key):
        keys = jax.random.split(key, batch)
        return shard(jax.vmap(wrapped.reset, (0, None))(keys, params)[1])

    return jax.jit(init), jax.jit(rollout)


def time_env(env, params, batch: int, steps: int, repeats: int, key, sharding=None) -> dict:
    init, rollout = make_rollout(env, params, batch, steps, sharding)
    states = init(key)
    t0 = time.perf_counter()
    states, total = rollout(key, states)
    jax.block_until_ready(total)
    compile_s = time.perf_counter() - t0
    times, cpu = [], []
    # Keys made before the clock: eager key ops compile on first use and would land in the first repeat.
    keys = jax.block_until_ready(list(jax.random.split(key, repeats)))
    for r in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        states, total = rollout(keys[r], states)
        jax.block_until_ready(total)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    median = statistics.median(times)
    # Steps per CPU-second of this process (all its threads): on a machine shared with other jobs this
    # says what the code costs, where wall-clock steps/s also says how much of the machine it got.
    return {"steps_per_s": batch * steps / median, "compile_s": compile_s, "median_s": median,
            "steps_per_cpu_s": batch * steps / statistics.median(cpu)}


def time_carracing(steps: int, seed: int = 0):
    """Gymnasium CarRacing-v3 steps/s with random actions (one env, this process); None without box2d."""
    try:
        import gymnasium
        import numpy as np

        env = gymnasium.make("CarRacing-v3")
    except Exception as err:  # gymnasium, box2d or pygame missing: the figure is simply not available
        print(f"CarRacing-v3 unavailable ({type(err).__name__}: {err}); install the 'bench' extra", file=sys.stderr)
        return None
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(20):  # warm-up: track generation and the first frames
        env.step(env.action_space.sample())
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    sps = steps / (time.perf_counter() - t0)
    env.close()
    del np
    return sps


def _env_and_params(cars: int, frame_size: int, pool: int, key):
    from jaxrace.sim.env import EnvConfig, RaceEnv

    env = RaceEnv(EnvConfig(num_cars=cars, frame_size=frame_size))
    return env, env.with_track_pool(env.default_params(), key, pool)


def sharded_worker(spec: dict) -> dict:
    """Runs in a subprocess started with N host devices: render steps/s with the batch sharded over them."""
    from jax.sharding import AxisType, NamedSharding, PartitionSpec

    devices = jax.device_count()
    mesh = jax.make_mesh((devices,), ("batch",), axis_types=(AxisType.Auto,))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    key = jax.random.PRNGKey(0)
    out = {"devices": devices}
    for frame_size, label in ((spec["frame_size"], "render"), (0, "no_render")):
        env, params = _env_and_params(spec["cars"], frame_size, spec["pool"], key)
        out[label] = {}
        for b in spec["batches"]:
            if b % devices:
                continue
            row = time_env(env, params, b, spec["steps"], spec["repeats"], key, sharding)
            out[label][str(b)] = row["steps_per_s"]
            out.setdefault(f"{label}_per_cpu_s", {})[str(b)] = row["steps_per_cpu_s"]
    return out


def run_sharded(spec: dict, devices: int) -> dict | None:
    """`sharded_worker` in a fresh interpreter whose CPU is split into `devices` XLA host devices."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}").strip()
    code = ("import json, sys; from jaxrace.cli.bench import sharded_worker; "
            "print(json.dumps(sharded_worker(json.loads(sys.argv[1]))))")
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        print(f"sharded run failed:\n{proc.stderr[-2000:]}", file=sys.stderr)
        return None
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_env_bench(args) -> dict:
    batches = parse_batches(args.batches)
    frame_size = getattr(args, "frame_size", 64)
    if frame_size < 16:
        raise UsageError(f"--frame-size must be >= 16, got {frame_size}")
    key = jax.random.PRNGKey(0)
    pool = 16
    print(f"jaxrace env throughput ({jax.device_count()} {jax.default_backend()} device(s), {args.cars} car(s), "
          f"{args.steps} steps x {args.repeats} repeats, median; frames {frame_size}x{frame_size}x3; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)", file=sys.stderr)
    rows = {"no_render": {}, "render": {}}
    per_cpu_s = {"no_render": {}, "render": {}}
    compile_s = {}
    for label, fs in (("no_render", 0), ("render", frame_size)):
        env, params = _env_and_params(args.cars, fs, pool, key)
        for b in batches:
            row = time_env(env, params, b, args.steps, args.repeats, key)
            rows[label][str(b)] = row["steps_per_s"]
            per_cpu_s[label][str(b)] = row["steps_per_cpu_s"]
            compile_s[f"{label}_{b}"] = row["compile_s"]

    sharded = None
    if getattr(args, "devices", 2) > 1:
        spec = {"cars": args.cars, "frame_size": frame_size, "pool": pool, "steps": args.steps,
                "repeats": args.repeats, "batches": [b for b in batches if b >= 64]}
        sharded = run_sharded(spec, args.devices)
    carracing = None if getattr(args, "no_carracing", False) else time_carracing(args.carracing_steps)

    def ratio(sps):
        return None if carracing is None or sps is None else sps / carracing

    print(f"{'batch':>8} {'no render':>12} {'render':>12} {'render/cpu-s':>13}"
          + (f" {'render ' + str(args.devices) + 'dev':>12}" if sharded else ""), file=sys.stderr)
    for b in batches:
        line = (f"{b:>8} {rows['no_render'][str(b)]:>12,.0f} {rows['render'][str(b)]:>12,.0f}"
                f" {per_cpu_s['render'][str(b)]:>13,.0f}")
        if sharded:
            v = sharded["render"].get(str(b))
            line += f" {v:>12,.0f}" if v else f" {'-':>12}"
        print(line, file=sys.stderr)
    render_1024 = rows["render"].get("1024")
    sharded_1024 = sharded["render"].get("1024") if sharded else None
    if carracing is not None:
        print(f"CarRacing-v3 (gymnasium, random actions, 1 env): {carracing:,.0f} steps/s", file=sys.stderr)
        for name, v in (("render 1024, 1 device", render_1024), (f"render 1024, {args.devices} devices", sharded_1024)):
            if v:
                print(f"ratio {name}: {v / carracing:,.0f}x", file=sys.stderr)
    result = {
        "no_render": rows["no_render"],
        "render": rows["render"],
        "per_cpu_s": per_cpu_s,
        "sharded": sharded,
        "carracing_v3": carracing,
        "ratio_1024": ratio(render_1024),
        "ratio_1024_sharded": ratio(sharded_1024),
        "compile_s": max(compile_s.values()),
        "compile_s_each": compile_s,
        "frame_size": frame_size,
        "devices": jax.device_count(),
        "cars": args.cars,
        "steps": args.steps,
    }
    if not args.json:
        return None
    return result
