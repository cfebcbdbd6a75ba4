"""Race GIF and track map: files written through the CLI, frames from the renderer, bad input rejected."""

import json

import numpy as np
import pytest

pytest.importorskip("imageio")
pytest.importorskip("matplotlib")

import imageio.v3 as iio  # noqa: E402

from jaxrace.cli import main  # noqa: E402
from jaxrace.viz.gif import LapVideoConfig, drive_expert_lap  # noqa: E402

SHORT = ["--size", "64", "--texture", "512", "--every", "10", "--max-seconds", "3"]


def test_render_command_writes_gif_and_map(tmp_path, capsys):
    gif, png = tmp_path / "lap.gif", tmp_path / "map.png"
    assert main(["render", "--seed", "2", "--out", str(gif), "--map", str(png), "--json", *SHORT]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == result["frames"] == 16  # 3 s at 10 steps (0.2 s) per frame, plus the start
    assert frames.shape[1:3] == (64, 64)
    assert not np.array_equal(frames[0], frames[-1])  # the car moved
    assert not result["lap_completed"] and 0 < result["fuel_left"] < 1
    image = iio.imread(png)
    assert image.ndim == 3 and min(image.shape[:2]) > 300


def test_expert_lap_is_completed_and_timed():
    cfg = LapVideoConfig(size=32, texture_size=256, frame_every=25, max_seconds=90.0)
    frames, tele, *_ = drive_expert_lap(0, cfg)
    assert frames.shape[1:] == (32, 32, 3) and frames.dtype == np.uint8
    assert tele["laps_done"][-1] == 1 and tele["laps_done"][-2] == 0  # stops right after the line
    assert 15.0 < tele["lap_time"][-1] < 60.0
    assert np.all(np.diff(tele["fuel"]) <= 0) and np.all(np.diff(tele["tire"]) <= 0)


@pytest.mark.parametrize(
    "bad",
    [["--out", "lap.mp4"], ["--map", "map.jpg"], ["--size", "8"], ["--texture", "1000"],
     ["--out", "/no/such/folder/lap.gif"]],
)
def test_render_command_rejects_bad_input(bad, capsys):
    assert main(["render", *bad]) == 2
    assert "error" in capsys.readouterr().err
