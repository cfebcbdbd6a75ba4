"""A GIF of the hierarchical agent's pit-stop lap, with the HUD, from the same renderer the driver sees.

The race is deterministic (greedy policies, fixed keys), so it is raced once more keeping the states of every
decision of the chosen lap; those are rendered afterwards at GIF size with a wider view, and annotated.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from jaxrace.race import evaluate, full_race
from jaxrace.race import report as race_eval
from jaxrace.race.full_race import PitStrategy
from jaxrace.sim import render
from jaxrace.sim.resources import COMPOUNDS

GIF_SIZE = 224  # pixels
GIF_VIEW = 110.0  # metres across: wide enough to see the pit section coming
EVERY = 2  # decisions per GIF frame


def write_pit_lap_gif(path: Path, seed: int, laps: int, *, track_cfg, mode, actor, actor_params, driver_env,
                      pit_net, pit_params, driver_table=None, pit_obs_dim: int = 3, max_frames: int = 400,
                      stint=None, stint_policy=None, race_fields=None, max_decisions=None) -> dict:
    """The learned pair's first pit-stop lap on held-out track `seed`. A stint strategist (stint, stint_policy,
    race_fields: race.stint_report.gif_race) races with the report's safety-car draw for the track, and its GIF
    shows the first stop made under the safety car if there is one."""
    from jaxrace.viz.gif import write_gif

    env = race_eval.race_env(track_cfg, mode, driver_env)
    params = env.default_params()
    if race_fields:
        params = params.replace(race=params.race.replace(**race_fields))
    repeat = driver_env["action_repeat"]
    if max_decisions is None:
        max_decisions = race_eval.max_decisions_for(laps, driver_table, float(params.race.dt), repeat)
    race = full_race.make_race(env, ("learned",), laps=laps, repeat=repeat, actor=actor, pit_net=pit_net,
                               pit_obs_dim=pit_obs_dim, max_decisions=max_decisions, snapshots=max_frames * EVERY,
                               stint=stint, stint_policy=stint_policy)
    track = evaluate.raced_track(seed, track_cfg)
    strat = jax.tree_util.tree_map(lambda x: x[None], PitStrategy.learned(laps))
    sc_key = race_eval.sc_keys([seed])[0] if stint is not None else None
    run = jax.jit(lambda lap: race(track, params, strat, actor_params, pit_params, None, lap, sc_key=sc_key))
    first = run(0)
    pitted = np.asarray(first.pitted[0])
    under = np.zeros_like(pitted)
    if stint is not None:
        under[int(first.sc_start[0]):int(first.sc_end[0])] = True
    chosen = np.flatnonzero(pitted & under) if (pitted & under).any() else np.flatnonzero(pitted)
    lap = int(chosen[0]) if chosen.size else 0  # the lap with the first stop (under a safety car), else lap 1
    log = first if lap == 0 else run(lap)
    count = int(log.snapshots["count"])
    states = jax.tree_util.tree_map(lambda x: x[:count:EVERY], log.snapshots["states"])
    _, state0 = jax.jit(env.reset_on_track)(jax.random.PRNGKey(0), track, params)
    view = render.RenderConfig(GIF_SIZE, GIF_VIEW, True, env.config.texture_size)

    def frame(pose):
        state = state0.replace(car=pose["car"], res=pose["res"], race=pose["race"])
        return env.render(state, params, view)[0]

    frames = np.asarray(jax.jit(jax.vmap(frame))(states))
    tele = jax.tree_util.tree_map(np.asarray, {
        "lap_clock": states["race"].race_time[:, 0] - states["race"].lap_start_time[:, 0],
        "race_time": states["race"].race_time[:, 0], "fuel": states["res"].fuel[:, 0],
        "tire": states["res"].tire[:, 0], "speed": states["car"].speed[:, 0],
        "box": states["race"].box_pending[:, 0], "pit_lane": states["race"].in_pit_lane[:, 0],
        "stops": states["race"].pit_stops[:, 0],
        "safety_car": ((states["race"].laps_done[:, 0] >= states["race"].sc_start[:, 0])
                       & (states["race"].laps_done[:, 0] < states["race"].sc_end[:, 0])),
        "compound": states["res"].compound[:, 0],
    })
    fps = 2.0 / (float(params.race.dt) * repeat * EVERY)  # twice real time
    write_gif(path, annotate(frames, tele, f"track {seed}  lap {lap + 1}/{laps}"), fps)
    return {"path": str(path), "frames": int(frames.shape[0]), "lap": lap + 1, "speedup": 2.0}


def annotate(frames, tele, title: str):
    from jaxrace.viz.gif import caption

    texts = []
    for i in range(len(frames)):
        status = "IN PIT LANE" if tele["pit_lane"][i] else ("BOX CALLED" if tele["box"][i] else "")
        sc = "  SAFETY CAR" if tele.get("safety_car") is not None and tele["safety_car"][i] else ""
        tyre = f" ({COMPOUNDS[int(tele['compound'][i])]})"
        texts.append("\n".join([
            title + sc, f"lap {tele['lap_clock'][i]:5.1f} s  race {tele['race_time'][i]:6.1f} s",
            f"fuel {100 * tele['fuel'][i]:4.1f}%  tire {100 * tele['tire'][i]:4.1f}%{tyre}",
            f"{3.6 * tele['speed'][i]:3.0f} km/h  stops {int(tele['stops'][i])}  {status}"]))
    return caption(frames, texts)
