"""The lap-time yardstick on held-out tracks 1000-1019 (the exact min-curvature line), old against new.

    python experiments/bench_reference.py [--seeds 1000-1019] [--min-time-steps 300]
                                          [--out experiments/results/reference_yardstick.txt]

Per track and mean, in simulated seconds, full tank and fresh tyres:
  centre_old  the centreline on the previous profile (256 points, explicit Euler, no rolling resistance in braking)
  adam_old    the previous "min-curvature" line (600 Adam steps on summed squared second differences) on the previous
              profile: the number the old yardstick reported
  adam_new    that same line on the new profile
  centre      the centreline on the new profile (periodic cubic spline, 4 samples per point, Heun in v^2)
  min_curv    the exact min-curvature line (integral of kappa^2 ds, linearised and solved exactly, re-linearised:
              3 frozen-tangent subproblems, then Gauss-Newton ones)
  min_time    projected Adam on the lap time from min_curv (best line kept)
and checks: the old objective's exact optimum against Adam's, the grid-halving change, the line computed alone
against in the batch of all tracks, the re-linearisation's last move, the solve times.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxrace.race import report
from jaxrace.sim import reference
from jaxrace.sim.car import GRAVITY
from jaxrace.sim.env import EnvConfig, RaceEnv

# -- the previous yardstick (an Adam-fitted line, replaced by sim/reference.py's exact solve), to compare against


def old_profile(ds, kappa, params, grip_scale=1.0, fuel=1.0):
    car = params.car
    n = ds.shape[0]
    mass = car.mass + params.resources.fuel_mass * fuel
    grip = car.mu * grip_scale * GRAVITY * jnp.ones(n)
    k = jnp.abs(kappa)
    v_corner = jnp.minimum(jnp.sqrt(grip / jnp.maximum(k, 1e-6)), car.top_speed)

    def room(v, i):
        return jnp.sqrt(jnp.maximum(grip[i] ** 2 - (v**2 * k[i]) ** 2, 0.0))

    def forward(v, i):
        drive = jnp.minimum(car.max_drive_force, car.max_power / jnp.maximum(v, 1.0)) / mass
        acc = jnp.minimum(drive, room(v, i)) - car.drag * v**2 / mass - car.rolling * GRAVITY
        v_next = jnp.minimum(jnp.sqrt(jnp.maximum(v**2 + 2 * acc * ds[i], 0.0)), v_corner[(i + 1) % n])
        return v_next, v_next

    idx = jnp.arange(2 * n) % n
    _, fwd = jax.lax.scan(forward, jnp.zeros(()), idx)
    v_fwd = jnp.minimum(jnp.roll(fwd[n:], 1), v_corner)

    def backward(v_next, i):
        dec = jnp.minimum(car.max_brake_force / mass, room(v_next, i)) + car.drag * v_next**2 / mass
        v_here = jnp.minimum(jnp.sqrt(v_next**2 + 2 * dec * ds[i]), v_fwd[i])
        return v_here, v_here

    _, bwd = jax.lax.scan(backward, v_fwd[0], idx[::-1])
    v = jnp.minimum(v_fwd, bwd[::-1][:n])
    return jnp.sum(ds / jnp.maximum(0.5 * (v + jnp.roll(v, -1)), 1e-3))


def old_objective_problem(track, margin=reference.MARGIN):
    """The previous objective, sum |p[i+1] - 2 p[i] + p[i-1]|^2 with p = centre + alpha n, as |A alpha - b|^2."""
    n = track.num_points
    normal = reference.normals(track)
    eye = jnp.eye(n)
    d2 = jnp.roll(eye, -1, axis=0) - 2 * eye + jnp.roll(eye, 1, axis=0)  # (d2 @ y)[i] = y[i+1] - 2 y[i] + y[i-1]
    a = jnp.concatenate([d2 * normal[None, :, 0], d2 * normal[None, :, 1]])
    b = -jnp.concatenate([reference._second_difference(track.xy[:, 0]), reference._second_difference(track.xy[:, 1])])
    lo, hi = reference.offset_bounds(track, margin)
    return a, b, lo, hi


def old_adam_offsets(track, margin=reference.MARGIN, iterations=600, lr=0.3):
    normal = jnp.stack([-jnp.sin(track.heading), jnp.cos(track.heading)], axis=-1)
    bound = track.half_width - margin

    def cost(alpha):
        p = track.xy + alpha[:, None] * normal
        second = jnp.roll(p, -1, axis=0) - 2 * p + jnp.roll(p, 1, axis=0)
        return jnp.sum(second**2)

    opt = optax.adam(lr)

    def body(carry, _):
        alpha, state = carry
        grads = jax.grad(cost)(alpha)
        updates, state = opt.update(grads, state)
        alpha = jnp.clip(optax.apply_updates(alpha, updates), -bound, bound)
        return (alpha, state), None

    alpha0 = jnp.zeros(track.num_points)
    (alpha, _), _ = jax.lax.scan(body, (alpha0, opt.init(alpha0)), None, iterations)
    return alpha


# -- the bench ----------------------------------------------------------------------------------------------


def timed(fn, *args):
    out = fn(*args)  # compile
    jax.block_until_ready(out)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1000-1019")
    ap.add_argument("--min-time-steps", type=int, default=reference.MIN_TIME_STEPS)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "reference_yardstick.txt"))
    args = ap.parse_args(argv)
    lo_s, hi_s = (int(x) for x in args.seeds.split("-"))
    seeds = list(range(lo_s, hi_s + 1))
    lines = []

    def say(text=""):
        print(text, flush=True)
        lines.append(text)

    env = RaceEnv(EnvConfig())
    params = env.default_params()
    cfg = env.config.track
    pool = report.held_out_pool(seeds, cfg)
    n_tracks = len(seeds)
    bound = cfg.half_width - reference.MARGIN
    say(f"reference yardstick, tracks {seeds[0]}-{seeds[-1]} ({n_tracks}), default TrackConfig ({cfg.num_points} "
        f"points), default EnvParams, full tank, fresh tyres, margin {reference.MARGIN} m")
    say(f"jax {jax.__version__}, {jax.devices()[0].platform}; times are wall seconds after compile, whole batch")
    say()

    vm = jax.vmap
    # the previous yardstick
    old_alpha, t_old_solve = timed(jax.jit(vm(old_adam_offsets)), pool)
    old_geom = jax.jit(vm(lambda t, a: old_profile(*reference.closed_geometry(reference.line_xy(t, a)), params,
                                                   t.friction)))
    centre_old = np.asarray(old_geom(pool, jnp.zeros_like(old_alpha)))
    adam_old = np.asarray(old_geom(pool, old_alpha))
    # the old objective solved exactly, to see how far Adam stopped from it
    exact_old, _ = timed(jax.jit(vm(lambda t: reference.box_lsq(*old_objective_problem(t)))), pool)
    old_obj = jax.jit(vm(lambda t, x: jnp.sum((old_objective_problem(t)[0] @ x - old_objective_problem(t)[1]) ** 2)))
    obj_adam, obj_exact = np.asarray(old_obj(pool, old_alpha)), np.asarray(old_obj(pool, exact_old[0]))

    # the new yardstick
    mc, t_mc = timed(jax.jit(vm(reference.min_curvature_offsets)), pool)
    lap = jax.jit(vm(lambda t, a: reference.line_lap_time(t, a, params)))
    lap_fine = jax.jit(vm(lambda t, a: reference.line_lap_time(t, a, params, substeps=2 * reference.SUBSTEPS)))
    centre, min_curv, adam_new = (np.asarray(lap(pool, a)) for a in (jnp.zeros_like(mc), mc, old_alpha))
    # the classic frozen-tangent form alone (every subproblem frozen): its fixed point, for comparison
    mc_frozen = jax.jit(vm(lambda t: reference.min_curvature_offsets(t, frozen=reference.RELINEARISE)))(pool)
    frozen_lap = np.asarray(lap(pool, mc_frozen))
    search = jax.jit(vm(lambda t, a: reference.min_time_offsets(t, params, a, steps=args.min_time_steps)))
    (mt, _), t_mt = timed(search, pool, mc)
    min_time = np.minimum(np.asarray(lap(pool, mt)), min_curv)

    energy = jax.jit(vm(lambda t, a: reference.curvature_energy(t.xy, offset=a[:, None] * reference.normals(t))))
    e_centre, e_old, e_mc, e_mt, e_frozen = (np.asarray(energy(pool, a))
                                             for a in (jnp.zeros_like(mc), old_alpha, mc, mt, mc_frozen))

    def at_bound(a):
        return np.mean(np.abs(np.asarray(a)) >= bound - 1e-4, axis=1)

    say("per track (s)")
    say(f"{'seed':>5} {'length':>7} {'centre_old':>10} {'adam_old':>9} {'adam_new':>9} {'centre':>8} {'min_curv':>9} "
        f"{'min_time':>9} {'mt/mc':>7} {'mc/adam':>8} {'at_bound adam/mc':>17}")
    lengths = np.asarray(pool.length)
    b_old, b_mc = at_bound(old_alpha), at_bound(mc)
    for i, s in enumerate(seeds):
        say(f"{s:>5} {lengths[i]:7.1f} {centre_old[i]:10.3f} {adam_old[i]:9.3f} {adam_new[i]:9.3f} {centre[i]:8.3f} "
            f"{min_curv[i]:9.3f} {min_time[i]:9.3f} {min_time[i] / min_curv[i]:7.4f} {min_curv[i] / adam_new[i]:8.4f} "
            f"{b_old[i]:8.3f}/{b_mc[i]:.3f}")
    say(f"{'mean':>5} {lengths.mean():7.1f} {centre_old.mean():10.3f} {adam_old.mean():9.3f} {adam_new.mean():9.3f} "
        f"{centre.mean():8.3f} {min_curv.mean():9.3f} {min_time.mean():9.3f} {np.mean(min_time / min_curv):7.4f} "
        f"{np.mean(min_curv / adam_new):8.4f} {b_old.mean():8.3f}/{b_mc.mean():.3f}")
    say()
    say("means over tracks")
    say(f"  min_curv vs adam line (both on the new profile): {100 * np.mean(min_curv / adam_new - 1):+.2f} % "
        f"(vs the old yardstick number: {100 * np.mean(min_curv / adam_old - 1):+.2f} %)")
    say(f"  min_time vs min_curv: {100 * np.mean(min_time / min_curv - 1):+.2f} % "
        f"({args.min_time_steps} steps; range {100 * np.min(min_time / min_curv - 1):+.2f} to "
        f"{100 * np.max(min_time / min_curv - 1):+.2f} %)")
    say(f"  new profile vs old on the centreline: {100 * np.mean(centre / centre_old - 1):+.2f} %; on the adam line: "
        f"{100 * np.mean(adam_new / adam_old - 1):+.2f} %")
    poly = jax.jit(vm(lambda t, a: reference.limit_profile(*reference.closed_geometry(reference.line_xy(t, a)),
                                                           params, t.friction)[1]))
    say("  the new profile on the old geometry (polyline, turning-angle curvature at the 256 points), mean: "
        + ", ".join(f"{name} {np.asarray(poly(pool, a)).mean():.3f}" for name, a in
                    (("centre", jnp.zeros_like(mc)), ("adam", old_alpha), ("min_curv", mc), ("min_time", mt))))
    say(f"  integral of kappa^2 ds (1/m): centreline {e_centre.mean():.4f}, adam {e_old.mean():.4f}, "
        f"min_curv {e_mc.mean():.4f}, min_time {e_mt.mean():.4f}")
    say(f"  frozen-tangent form only (its fixed point, not the minimum): lap {frozen_lap.mean():.3f} s "
        f"({100 * np.mean(frozen_lap / min_curv - 1):+.2f} % vs min_curv), integral {e_frozen.mean():.4f} 1/m")
    gap = obj_adam / obj_exact - 1
    say(f"  the old objective (summed squared second differences): Adam stops {100 * gap.mean():.1f} % above its "
        f"exact bounded optimum (range {100 * gap.min():.1f}-{100 * gap.max():.1f} %); points at a bound: "
        f"Adam {100 * b_old.mean():.1f} %, exact old objective {100 * at_bound(exact_old[0]).mean():.1f} %, "
        f"min_curv {100 * b_mc.mean():.1f} %")
    say()

    samples = cfg.num_points * reference.SUBSTEPS
    say(f"grid: {reference.SUBSTEPS} spline samples per track point, step = length / {samples} = "
        f"{lengths.min() / samples:.2f}-{lengths.max() / samples:.2f} m (mean {lengths.mean() / samples:.2f} m)")
    for name, a, t in (("centre", jnp.zeros_like(mc), centre), ("min_curv", mc, min_curv), ("min_time", mt, None)):
        t = np.asarray(lap(pool, a)) if t is None else t
        change = np.abs(np.asarray(lap_fine(pool, a)) / t - 1)
        say(f"  halving the step, {name:>8}: max {100 * change.max():.4f} %, mean {100 * change.mean():.4f} %")
    coarse = jax.jit(vm(lambda t, a: reference.line_lap_time(t, a, params, substeps=reference.SUBSTEPS // 2)))
    change = np.abs(np.asarray(coarse(pool, mc)) / min_curv - 1)
    say(f"  doubling it instead ({reference.SUBSTEPS // 2} samples), min_curv: max {100 * change.max():.4f} %")
    say()

    one = jax.jit(reference.min_curvature_offsets)
    diffs, t_alone = [], []
    for i in range(n_tracks):
        track = jax.tree_util.tree_map(lambda a, i=i: a[i], pool)
        alpha, dt = timed(one, track)
        t_alone.append(dt)
        diffs.append(float(jnp.max(jnp.abs(alpha - mc[i]))))
    more = jax.jit(vm(lambda t: reference.min_curvature_offsets(t, relinearise=reference.RELINEARISE + 1)))(pool)
    say(f"min_curv alone vs in the batch of {n_tracks}: max |d alpha| = {max(diffs):.2e} m")
    say(f"re-linearisation: one more subproblem moves the line by max {float(jnp.max(jnp.abs(more - mc))):.2e} m, "
        f"median over tracks {float(jnp.median(jnp.max(jnp.abs(more - mc), axis=1))):.2e} m")
    steer = params.car
    beta = np.arctan(0.5 * np.tan(steer.max_steer))
    k_steer = np.cos(beta) * np.tan(steer.max_steer) / steer.wheelbase
    kmax = jax.jit(vm(lambda t, a: jnp.max(jnp.abs(reference.spline_samples(
        t.xy, reference.SUBSTEPS, a[:, None] * reference.normals(t))[1]))))
    say(f"max |kappa| (1/m): centreline {float(jnp.max(kmax(pool, jnp.zeros_like(mc)))):.4f}, min_curv "
        f"{float(jnp.max(kmax(pool, mc))):.4f}, min_time {float(jnp.max(kmax(pool, mt))):.4f}; the steering allows "
        f"{k_steer:.4f}")
    say()
    say(f"solve times (s, {n_tracks} tracks vmapped): old Adam line {t_old_solve:.2f}, exact min_curv {t_mc:.2f} "
        f"({reference.RELINEARISE} subproblems), min_time search {t_mt:.2f} ({args.min_time_steps} steps); min_curv "
        f"alone {np.mean(t_alone):.2f} per track")

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
