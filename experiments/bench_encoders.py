"""Driver encoder candidates on this CPU: forward and forward+backward+Adam samples/s, side by side.

    .venv/bin/python experiments/bench_encoders.py [--batch 256] [--repeats 5] [--lstm]

With --lstm each encoder feeds an LSTM (256) over 16-step sequences, as the driver does. Medians of repeats.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from jaxrace.learn.encoders import ENCODERS


class WithLSTM(nn.Module):
    encoder: nn.Module
    hidden: int = 256

    @nn.compact
    def __call__(self, frames):  # (B, T, H, W, C)
        z = self.encoder(frames)
        cell = nn.OptimizedLSTMCell(self.hidden)
        carry = cell.initialize_carry(jax.random.PRNGKey(0), z[:, 0].shape)
        scan = nn.scan(lambda c, carry, x: c(carry, x), variable_broadcast="params", split_rngs={"params": False},
                       in_axes=1, out_axes=1)
        _, out = scan(cell, carry, z)
        return out


def timed(fn, *args, repeats):
    out = fn(*args)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench(name, batch, repeats, lstm, seq=16):
    model = ENCODERS[name]()
    if lstm:
        model = WithLSTM(model)
        frames = jnp.zeros((batch // seq, seq, 64, 64, 3), jnp.uint8)
    else:
        frames = jnp.zeros((batch, 64, 64, 3), jnp.uint8)
    frames = frames + jax.random.randint(jax.random.PRNGKey(1), frames.shape, 0, 255).astype(jnp.uint8)
    params = model.init(jax.random.PRNGKey(0), frames)
    opt = optax.adam(3e-4)
    opt_state = opt.init(params)
    fwd = jax.jit(lambda p, x: model.apply(p, x).sum())

    @jax.jit
    def train_step(p, s, x):
        loss, g = jax.value_and_grad(lambda p: (model.apply(p, x) ** 2).mean())(p)
        u, s = opt.update(g, s, p)
        return optax.apply_updates(p, u), s, loss

    t_fwd = timed(fwd, params, frames, repeats=repeats)
    t_train = timed(train_step, params, opt_state, frames, repeats=repeats)
    n_params = sum(x.size for x in jax.tree_util.tree_leaves(params))
    return {"fwd_sps": batch / t_fwd, "train_sps": batch / t_train, "params": int(n_params)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--lstm", action="store_true", help="encoder + LSTM256 over 16-step sequences")
    ap.add_argument("--encoders", default=",".join(ENCODERS))
    args = ap.parse_args()
    rows = {}
    print(f"{'encoder':>8} {'fwd/s':>10} {'fwd+bwd+adam/s':>15} {'params':>10}   (batch {args.batch}, "
          f"{jax.device_count()} device, lstm={args.lstm})")
    for name in args.encoders.split(","):
        r = bench(name, args.batch, args.repeats, args.lstm)
        rows[name] = r
        print(f"{name:>8} {r['fwd_sps']:>10,.0f} {r['train_sps']:>15,.0f} {r['params']:>10,}", flush=True)
    ref = rows.get("nature")
    if ref:
        for name, r in rows.items():
            print(f"{name:>8}: {r['train_sps'] / ref['train_sps']:.1f}x NatureCNN's training throughput")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
