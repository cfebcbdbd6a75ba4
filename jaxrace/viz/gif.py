"""GIFs from the renderer the driver sees, with a larger frame and a wider view: one lap of the scripted expert
(`jaxrace render`), captions written over the frames (PIL), the GIF file (imageio; both the `viz` extra)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.sim.env import EnvConfig, RaceEnv
from jaxrace.sim.expert import expert_action, speed_profile


@dataclass(frozen=True)
class LapVideoConfig:
    size: int = 256  # GIF frame size, pixels
    view_metres: float = 96.0  # a wider view than the driver's 48 m, so a person sees the corners coming
    texture_size: int = 2048  # finer map than training's, since a GIF pixel is smaller than a training one
    frame_every: int = 5  # env steps per GIF frame (0.1 s at dt = 0.02: real time at 10 fps)
    max_seconds: float = 120.0  # stop here even if the lap is not done (simulated time)


def drive_expert_lap(seed: int, cfg: LapVideoConfig = LapVideoConfig()):
    """One lap from a standing start by the scripted expert on the track of `seed`.

    Returns (frames (T, H, W, 3) uint8, telemetry dict of (T,) arrays, env, state at reset, params). Frames stop
    at the first one after the line is crossed (or at max_seconds).
    """
    env = RaceEnv(EnvConfig(num_cars=1, frame_size=cfg.size, view_metres=cfg.view_metres,
                            texture_size=cfg.texture_size))
    params = env.default_params(num_laps=2)  # not 1: a finisher stops at the line, and the GIF would too
    _, state0 = jax.jit(env.reset)(jax.random.PRNGKey(seed), params)
    profile = jax.jit(speed_profile)(state0.track, params)
    steps_per_frame = cfg.frame_every
    max_frames = int(math.ceil(cfg.max_seconds / float(params.race.dt) / steps_per_frame)) + 1
    frames_per_call = 50  # host loop over jitted chunks: stop soon after the line, keep memory small

    def advance_one_frame(state, key):
        def one_step(state, k):
            action = expert_action(state, params, profile)
            _, state, _, _, _ = env.step(k, state, action, params)
            return state, None

        state, _ = jax.lax.scan(one_step, state, jax.random.split(key, steps_per_frame))
        return state, _telemetry(env, state, params)

    run = jax.jit(lambda state, key: jax.lax.scan(advance_one_frame, state, jax.random.split(key, frames_per_call)))
    first = jax.device_get(jax.jit(lambda state: _telemetry(env, state, params))(state0))
    chunks = [jax.tree_util.tree_map(lambda a: np.asarray(a)[None], first)]
    state, key, count = state0, jax.random.PRNGKey(seed + 1), 1
    while count < max_frames and not chunks[-1]["laps_done"][-1] >= 1:
        key, k = jax.random.split(key)
        state, tele = run(state, k)
        chunks.append(jax.device_get(tele))
        count += frames_per_call
    tele = {k: np.concatenate([c[k] for c in chunks])[:max_frames] for k in chunks[0]}
    done = np.flatnonzero(tele["laps_done"] >= 1)
    end = int(done[0]) + 1 if done.size else len(tele["laps_done"])
    tele = {k: v[:end] for k, v in tele.items()}
    frames = tele.pop("frame")
    return frames, tele, env, state0, params


def _telemetry(env, state, params):
    car, race, res = state.car, state.race, state.res
    running = race.race_time[0] - race.lap_start_time[0]
    return {
        "frame": env.render(state, params)[0],
        "race_time": race.race_time[0],
        "lap_time": jnp.where(race.laps_done[0] >= 1, race.last_lap_time[0], running),
        "laps_done": race.laps_done[0],
        "fuel": res.fuel[0],
        "tire": res.tire[0],
        "speed": car.speed[0],
    }


def annotate(frames, tele, title: str = ""):
    """Frames with a text box: lap, lap time, fuel, tire, speed (PIL, host side)."""
    texts = []
    for i in range(len(frames)):
        done = tele["laps_done"][i] >= 1
        texts.append("\n".join([
            f"{title}lap {'1 done' if done else 1}  {clock(tele['lap_time'][i])}",
            f"fuel {100 * tele['fuel'][i]:.1f}%  tire {100 * tele['tire'][i]:.1f}%",
            f"{3.6 * tele['speed'][i]:.0f} km/h",
        ]))
    return caption(frames, texts)


def caption(frames, texts):
    """Each frame with its text in a black box at the top left (PIL, host side)."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default(size=max(9, frames.shape[1] // 20))
    out = []
    for frame, text in zip(frames, texts):
        img = Image.fromarray(frame)
        draw = ImageDraw.Draw(img)
        box = draw.multiline_textbbox((4, 3), text, font=font)
        draw.rectangle((box[0] - 2, box[1] - 2, box[2] + 2, box[3] + 2), fill=(0, 0, 0))
        draw.multiline_text((4, 3), text, font=font, fill=(255, 255, 255))
        out.append(np.asarray(img))
    return np.stack(out)


def clock(seconds: float) -> str:
    """m:ss.cc of a race or lap clock (negative readings show as 0)."""
    seconds = max(float(seconds), 0.0)
    return f"{int(seconds // 60)}:{seconds % 60:05.2f}"


def write_gif(path, frames, fps: float) -> None:
    import imageio.v3 as iio

    iio.imwrite(path, frames, extension=".gif", duration=1000.0 / fps, loop=0)
