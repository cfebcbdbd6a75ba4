"""Human play: drive the car yourself with the keyboard, on the track `jaxrace race --seed S` uses.

The window shows the frame the agent sees (same renderer, same HUD strip at the bottom), rendered at
`frame_size` pixels (192 by default, with a 96 m view) and scaled up by an integer `scale` (window =
frame_size * scale pixels per side; 3 -> 576 px). Text drawn by pygame over it: lap k/N, the running lap time,
the last lap, the race clock, fuel, tire, speed, stops and BOX while a stop is requested.

Keys: LEFT / RIGHT (or A / D) steer (ramped: full lock in about 0.17 s), UP (W) throttle, DOWN (S) brake,
ENTER asks for a pit stop this lap (it latches until served in the pit section, just before the line), ESC or
closing the window quits. Each window frame advances `steps_per_frame` physics steps of dt = 0.02 s (2 -> 25
frames per second of real time, kept to real time by pygame's clock).

Every completed lap is a row of the lap CSV (jaxrace.io.laps_csv), rewritten atomically after each lap and when
the race ends however it ends; `jaxrace race --human laps.csv` reads it back.

pygame is the `play` extra and is imported only here, when a race starts; jax too, so bad flags are reported
before anything opens or compiles. The command's flags are checked in jaxrace.cli.play.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path

from jaxrace.errors import DisplayError
from jaxrace.io.laps_csv import write_laps_csv
from jaxrace.viz.gif import clock

DEFAULT_FRAME_SIZE = 192  # rendered pixels per side (the driver trains on 64; a person needs more)
DEFAULT_SCALE = 3  # window = frame_size * scale pixels per side (576 px)
DEFAULT_VIEW_METRES = 96.0  # as the render GIFs: a person sees the corners coming
DEFAULT_TEXTURE = 2048
STEPS_PER_FRAME = 2  # physics steps per window frame: 25 fps at dt = 0.02 s
STEER_RATE = 6.0  # steering units per second the keys move the wheel (0 -> full lock in 1/6 s)
NO_TIME_LIMIT = 1_000_000_000  # env max_steps for play: only the flag, a crash, a stall or the player ends it
INSTALL_HINT = "pygame is not installed: pip install -e '.[play]'"


# ---------------------------------------------------------------------------------------------------------
# Keys


def key_action(pressed, steer: float, frame_dt: float, rate: float = STEER_RATE):
    """(steer, throttle, brake) from the held keys; steer ramps from its last value at `rate` per second.

    Positive steer turns left (yaw grows, jaxrace.sim.car; the view's left is the car's left), so LEFT is +1.
    """
    import pygame

    def held(*keys):
        return any(bool(pressed[k]) for k in keys)

    target = float(held(pygame.K_LEFT, pygame.K_a)) - float(held(pygame.K_RIGHT, pygame.K_d))
    step = rate * frame_dt
    steer = steer + min(max(target - steer, -step), step)
    throttle = 1.0 if held(pygame.K_UP, pygame.K_w) else 0.0
    brake = 1.0 if held(pygame.K_DOWN, pygame.K_s) else 0.0
    return steer, throttle, brake


def import_pygame():
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    return pygame


# ---------------------------------------------------------------------------------------------------------
# Compiled programs (cached per static config, so repeated races in one process compile once)


@functools.lru_cache(maxsize=8)
def _programs(config, steps_per_frame: int, autopilot):
    """(make_track(seed), reset(track, params), advance(state, params, action, box, key))."""
    import jax
    import jax.numpy as jnp

    from jaxrace.race.evaluate import raced_track
    from jaxrace.sim.env import RaceEnv

    env = RaceEnv(config)

    def make_track(seed):
        return raced_track(int(seed), config.track)  # the track the reports race for this seed, to the last bit

    def reset(track, params):
        obs, state = env.reset_on_track(jax.random.PRNGKey(0), track, params)
        return state, obs.frame[0]

    def advance(state, params, action, box, key):
        """`steps_per_frame` physics steps under the held action (or the autopilot's, with the box request
        of the keys added). Per-step scalars of car 0 for the laps, then the frame of the last state."""

        def one(state, k):
            a = action if autopilot is None else autopilot(state, params)
            a = jnp.asarray(a, jnp.float32).reshape(1, 4)
            a = a.at[:, 3].set(jnp.maximum(a[:, 3], box))
            _, state, _, done, info = env.step(k, state, a, params)
            race = state.race
            out = {
                "lap": info["lap"][0],
                "lap_completed": info["lap_completed"][0],
                "lap_time": info["lap_time"][0],
                "line_time": race.lap_start_time[0],  # the race clock at the last line crossed
                "race_time": info["race_time"][0],
                "fuel": info["fuel"][0],
                "tire": info["tire"][0],
                "pit_stops": info["pit_stops"][0],
                "pit_served": info["pit_served"][0],
                "box_pending": info["box_pending"][0],
                "speed": info["speed"][0],
                "finished": info["finished"][0],
                "crashed": info["crashed"][0],
                "stalled": info["stalled"][0],
                "truncated": info["truncated"],
                "done": done,
            }
            return state, out

        state, steps = jax.lax.scan(one, state, jax.random.split(key, steps_per_frame))
        # the frames inside the scan are dead code (XLA drops them): render the last state only
        return state, env.render(state, params)[0], steps

    return make_track, jax.jit(reset), jax.jit(advance)


# ---------------------------------------------------------------------------------------------------------
# The race


def play(seed: int, laps: int, *, keys=None, events=None, max_seconds: float | None = None,
         out="laps.csv", scale: int = DEFAULT_SCALE, realtime: bool = True, autopilot=None,
         frame_size: int = DEFAULT_FRAME_SIZE, texture_size: int = DEFAULT_TEXTURE,
         steps_per_frame: int = STEPS_PER_FRAME) -> dict:
    """Race `laps` laps on the track of `seed` in a pygame window; returns the summary dict.

    keys(): the held keys, indexable by pygame key constants (default pygame.key.get_pressed).
    events(): the new pygame events (default pygame.event.get): KEYDOWN ESC or QUIT quits, KEYDOWN RETURN
        (or keypad ENTER) asks for a pit stop. Either can be scripted for a headless run (SDL_VIDEODRIVER=dummy).
    max_seconds: stop after this much driving (physics steps x dt; the 15 s a stop adds to the race clock
        does not count). realtime=False runs as fast as it can (tests), otherwise the window is held to dt.
    autopilot(state, params) -> (1, 4) action: drives instead of the keys (tests); ENTER still adds a box
        request. Traced inside the compiled step, and a compile-cache key, so pass the same function to reuse.

    The CSV at `out` is rewritten after every lap and when the race ends (however it ends), so it always holds
    the laps done so far. Returned: seed, laps, laps_completed, lap_times_s, race_time_s, finished, csv,
    pit_stops, box_pending (a stop requested and not yet served at the end), ended ("flag", "crash", "stall",
    "quit", "time" or "limit").
    """
    pygame = import_pygame()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxrace.sim.env import EnvConfig, RaceEnv

    out = Path(out)
    config = EnvConfig(num_cars=1, frame_size=frame_size, view_metres=DEFAULT_VIEW_METRES,
                       texture_size=texture_size)
    make_track, reset, advance = _programs(config, steps_per_frame, autopilot)
    params = RaceEnv(config).default_params(num_laps=laps, max_steps=NO_TIME_LIMIT)
    dt = float(params.race.dt)
    frame_dt = dt * steps_per_frame
    max_steps = None if max_seconds is None else int(math.ceil(max_seconds / dt - 1e-6))
    keys = keys or pygame.key.get_pressed
    events = events or pygame.event.get

    rows: list[dict] = []
    summary = {"seed": int(seed), "laps": int(laps), "laps_completed": 0, "lap_times_s": [], "race_time_s": 0.0,
               "finished": False, "csv": str(out), "pit_stops": 0, "box_pending": False, "ended": "quit"}
    started = False  # the CSV is touched only once a race has started (not when the window fails)
    pygame.display.init()
    pygame.font.init()
    try:
        side = frame_size * scale
        try:
            screen = pygame.display.set_mode((side, side))
        except pygame.error as err:
            raise DisplayError(f"cannot open a window ({err}); a display is needed to play") from None
        pygame.display.set_caption(f"jaxrace play - seed {seed} - arrows drive, Enter: box this lap, Esc: quit")
        font = pygame.font.Font(None, max(14, side // 26))
        big = pygame.font.Font(None, max(20, side // 10))
        _banner(pygame, screen, big, "compiling ...")
        pygame.event.pump()

        track = make_track(jnp.asarray(seed, jnp.int32))
        state, frame = reset(track, params)
        key = jax.random.PRNGKey(seed + 1)
        zero = jnp.zeros((1, 4), jnp.float32)
        jax.block_until_ready(advance(state, params, zero, jnp.float32(0.0), key))  # compile before the clock

        started = True
        ticker = pygame.time.Clock()
        tele = {"lap": 0, "lap_time": 0.0, "line_time": 0.0, "race_time": 0.0, "fuel": 1.0, "tire": 1.0,
                "pit_stops": 0, "box_pending": False, "speed": 0.0}
        frame = np.asarray(frame)
        steer, steps, stops_at_lap_start, ended = 0.0, 0, 0, None
        while ended is None:
            box = 0.0
            for ev in events():
                if ev.type == pygame.QUIT or (ev.type == pygame.KEYDOWN and ev.key == pygame.K_ESCAPE):
                    ended = "quit"
                elif ev.type == pygame.KEYDOWN and ev.key in (pygame.K_RETURN, pygame.K_KP_ENTER):
                    box = 1.0
            if ended:
                break
            steer, throttle, brake = key_action(keys(), steer, frame_dt)
            action = jnp.asarray([[steer, throttle, brake, 0.0]], jnp.float32)
            key, k = jax.random.split(key)
            state, frame, per_step = advance(state, params, action, jnp.float32(box), k)
            per_step, frame = jax.device_get((per_step, frame))
            steps += steps_per_frame
            for i in range(steps_per_frame):
                if per_step["lap_completed"][i]:
                    stops = int(per_step["pit_stops"][i])
                    rows.append({"lap": int(per_step["lap"][i]), "lap_time_s": float(per_step["lap_time"][i]),
                                 "fuel": float(per_step["fuel"][i]), "tire": float(per_step["tire"][i]),
                                 "pitted": stops > stops_at_lap_start,
                                 "race_time_s": float(per_step["line_time"][i])})
                    stops_at_lap_start = stops
                    write_laps_csv(out, seed, rows)
            tele = {name: per_step[name][-1].item() for name in tele}
            if per_step["finished"][-1]:
                ended = "flag"
            elif per_step["crashed"][-1]:
                ended = "crash"
            elif per_step["stalled"][-1]:
                ended = "stall"
            elif per_step["done"][-1]:
                ended = "limit"
            elif max_steps is not None and steps >= max_steps:
                ended = "time"
            _draw(pygame, screen, font, frame, tele, laps)
            pygame.display.flip()
            if realtime:
                ticker.tick(1.0 / frame_dt)
        summary.update(ended=ended, pit_stops=int(tele["pit_stops"]), box_pending=bool(tele["box_pending"]),
                       race_time_s=float(tele["line_time"] if ended == "flag" else tele["race_time"]))
        if realtime and ended in ("flag", "crash", "stall"):
            text = {"flag": f"FINISHED {clock(summary['race_time_s'])}", "crash": "CRASHED",
                    "stall": "OUT OF FUEL"}[ended]
            _banner(pygame, screen, big, text, keep=True)
            _wait_for_key(pygame, events, seconds=4.0)
    finally:
        if started:
            write_laps_csv(out, seed, rows)
        pygame.display.quit()
    summary.update(laps_completed=len(rows), lap_times_s=[round(r["lap_time_s"], 4) for r in rows],
                   finished=summary["ended"] == "flag")
    return summary


def _draw(pygame, screen, font, frame, tele, laps: int) -> None:
    """The env frame scaled to the window (nearest neighbour), and the text HUD in a box at the top left."""
    side = screen.get_width()
    surface = pygame.surfarray.make_surface(frame.swapaxes(0, 1))  # surfarray is (width, height, 3)
    screen.blit(pygame.transform.scale(surface, (side, side)), (0, 0))
    lap_now = min(int(tele["lap"]) + 1, laps)
    running = max(float(tele["race_time"]) - float(tele["line_time"]), 0.0)
    last = clock(tele["lap_time"]) if tele["lap"] > 0 else "-"
    lines = [
        f"lap {lap_now}/{laps}   {clock(running)}",
        f"last {last}   race {clock(tele['race_time'])}",
        f"fuel {100 * tele['fuel']:.1f}%   tire {100 * tele['tire']:.1f}%",
        f"{3.6 * tele['speed']:.0f} km/h   stops {int(tele['pit_stops'])}",
    ]
    rendered = [font.render(t, True, (255, 255, 255)) for t in lines]
    if tele["box_pending"]:
        rendered.append(font.render("BOX", True, (255, 200, 0)))
    pad = max(3, side // 150)
    width = max(r.get_width() for r in rendered) + 2 * pad
    height = sum(r.get_height() for r in rendered) + 2 * pad
    box = pygame.Surface((width, height))
    box.set_alpha(170)
    box.fill((0, 0, 0))
    screen.blit(box, (pad, pad))
    y = 2 * pad
    for r in rendered:
        screen.blit(r, (2 * pad, y))
        y += r.get_height()


def _banner(pygame, screen, font, text: str, keep: bool = False) -> None:
    if not keep:
        screen.fill((20, 20, 20))
    label = font.render(text, True, (255, 255, 255))
    rect = label.get_rect(center=screen.get_rect().center)
    back = pygame.Surface((rect.width + 20, rect.height + 12))
    back.set_alpha(190)
    back.fill((0, 0, 0))
    screen.blit(back, (rect.x - 10, rect.y - 6))
    screen.blit(label, rect)
    pygame.display.flip()


def _wait_for_key(pygame, events, seconds: float) -> None:
    """After the race: hold the last picture until a key, a close or `seconds`."""
    ticker, waited = pygame.time.Clock(), 0.0
    while waited < seconds:
        if any(ev.type in (pygame.QUIT, pygame.KEYDOWN) for ev in events()):
            return
        waited += ticker.tick(30) / 1000.0
