"""Throughput benchmarks behind `jaxrace bench ...` (printing lives here, not in the simulation)."""

from __future__ import annotations

import statistics
import sys
import time

import jax
import jax.numpy as jnp

from jaxrace.cli import UsageError


def parse_batches(text: str) -> list[int]:
    try:
        batches = [int(b) for b in text.split(",") if b.strip()]
    except ValueError:
        raise UsageError(f"--batches must be comma-separated integers, got {text!r}") from None
    if not batches or any(b < 1 for b in batches):
        raise UsageError(f"--batches must be positive integers, got {text!r}")
    return batches


def make_rollout(env, params, batch: int, steps: int):
    """A jitted function running `steps` vmapped env steps (random actions, auto-reset) over `batch` envs."""
    from jaxrace.sim.wrappers import AutoReset

    wrapped = AutoReset(env)
    n = env.num_cars

    def rollout(key, states):
        def body(carry, _):
            key, states = carry
            key, k_act, k_step = jax.random.split(key, 3)
            # Random but drivable actions: mostly throttle, some steering noise, no pit requests.
            u = jax.random.uniform(k_act, (batch, n, 4))
            action = jnp.stack([u[..., 0] * 2 - 1, 0.3 + 0.7 * u[..., 1], 0.2 * u[..., 2], 0 * u[..., 3]], axis=-1)
            keys = jax.random.split(k_step, batch)
            _, states, reward, done, _ = jax.vmap(wrapped.step, (0, 0, 0, None))(keys, states, action, params)
            return (key, states), reward.sum()

        (key, states), rewards = jax.lax.scan(body, (key, states), None, steps)
        return states, rewards.sum()

    def init(key):
        keys = jax.random.split(key, batch)
        return jax.vmap(wrapped.reset, (0, None))(keys, params)[1]

    return jax.jit(init), jax.jit(rollout)


def time_env(env, params, batch: int, steps: int, repeats: int, key) -> dict:
    init, rollout = make_rollout(env, params, batch, steps)
    states = init(key)
    t0 = time.perf_counter()
    states, total = rollout(key, states)
    jax.block_until_ready(total)
    compile_s = time.perf_counter() - t0
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        states, total = rollout(jax.random.fold_in(key, r), states)
        jax.block_until_ready(total)
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    return {"steps_per_s": batch * steps / median, "compile_s": compile_s, "median_s": median}


def run_env_bench(args) -> dict:
    from jaxrace.sim.env import EnvConfig, RaceEnv

    batches = parse_batches(args.batches)
    env = RaceEnv(EnvConfig(num_cars=args.cars))
    key = jax.random.PRNGKey(0)
    params = env.with_track_pool(env.default_params(), key, 16)
    rows = {}
    print(f"jaxrace env throughput ({jax.device_count()} {jax.default_backend()} device(s), {args.cars} car(s), "
          f"{args.steps} steps x {args.repeats} repeats, median)", file=sys.stderr)
    print(f"{'batch':>8} {'steps/s':>14} {'compile s':>10}", file=sys.stderr)
    for b in batches:
        row = time_env(env, params, b, args.steps, args.repeats, key)
        rows[str(b)] = row
        print(f"{b:>8} {row['steps_per_s']:>14,.0f} {row['compile_s']:>10.2f}", file=sys.stderr)
    result = {
        "no_render": {k: v["steps_per_s"] for k, v in rows.items()},
        "compile_s": max(v["compile_s"] for v in rows.values()),
        "devices": jax.device_count(),
        "cars": args.cars,
        "steps": args.steps,
    }
    if not args.json:
        return None
    return result
