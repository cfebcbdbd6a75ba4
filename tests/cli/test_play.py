"""`jaxrace play`, headless: SDL's dummy video driver, scripted keys and events, an autopilot for whole laps."""

import os

os.environ["SDL_VIDEODRIVER"] = "dummy"  # before pygame opens a display: no window, no screen needed
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import argparse  # noqa: E402
import collections  # noqa: E402

import pytest  # noqa: E402

pygame = pytest.importorskip("pygame")

import jax  # noqa: E402

from jaxrace import play as play_mod  # noqa: E402
from jaxrace.cli import play as play_cli  # noqa: E402
from jaxrace.cli.args import UsageError  # noqa: E402
from jaxrace.io import laps_csv  # noqa: E402
from jaxrace.race.evaluate import held_out_track  # noqa: E402
from jaxrace.sim.env import RaceEnv  # noqa: E402
from jaxrace.sim.expert import expert_action, speed_profile  # noqa: E402
from jaxrace.sim.track import TrackConfig  # noqa: E402

SMALL = dict(frame_size=64, texture_size=512, scale=1, realtime=False)  # every test shares these programs
HEADER = "seed,lap,lap_time_s,fuel,tire,pitted,race_time_s"
_PROFILE = {}


@pytest.fixture(scope="module")
def expert():
    """The scripted expert as an autopilot on the seed-0 track (its speed profile computed once)."""
    if not _PROFILE:
        track = jax.jit(held_out_track, static_argnums=1)(0, TrackConfig())
        _PROFILE["p"] = jax.jit(speed_profile)(track, RaceEnv().default_params())
    return _expert


def _expert(state, params):  # one function object: the compiled step is cached on it
    return expert_action(state, params, _PROFILE["p"])


def held(*names):
    pressed = collections.defaultdict(bool)
    for name in names:
        pressed[getattr(pygame, name)] = True
    return pressed


def scripted_events(script):
    """events() for play: {frame index: [key names pressed down on that frame]}."""
    count = [0]

    def events():
        now = script.get(count[0], [])
        count[0] += 1
        return [pygame.event.Event(pygame.KEYDOWN, key=getattr(pygame, k)) for k in now]

    return events


def lines(path):
    return path.read_text().splitlines()


def test_expert_finishes_a_lap_with_a_stop_and_the_csv_reads_back(tmp_path, expert):
    out = tmp_path / "laps.csv"
    result = play_mod.play(0, 1, autopilot=expert, events=scripted_events({3: ["K_RETURN"]}), max_seconds=90.0,
                           out=out, **SMALL)
    assert result["ended"] == "flag" and result["finished"] is True
    assert result["laps_completed"] == 1 and result["pit_stops"] == 1 and not result["box_pending"]
    lap = result["lap_times_s"][0]
    assert 15.0 + 20.0 < lap < 15.0 + 60.0  # the stop's 15 s are on the lap's clock
    assert result["race_time_s"] == pytest.approx(lap, abs=1e-3)  # standing start on the line
    assert result["csv"] == str(out)
    text = lines(out)
    assert text[0] == HEADER and len(text) == 2 and text[1].startswith("0,1,")
    back = laps_csv.read_laps_csv(out)
    assert back["seed"] == 0 and len(back["laps"]) == 1
    row = back["laps"][0]
    assert row["lap"] == 1 and row["pitted"] is True
    assert row["lap_time_s"] == pytest.approx(lap, abs=1e-3)
    assert row["race_time_s"] == pytest.approx(result["race_time_s"], abs=1e-3)
    assert row["fuel"] > 0.98 and row["tire"] > 0.98  # refilled at the box, 52 m before the line


def test_escape_mid_race_keeps_the_laps_so_far(tmp_path, expert):
    out = tmp_path / "laps.csv"
    # lap 1 takes about 29 s = 730 frames of 0.04 s; Esc at 36 s, in lap 2
    result = play_mod.play(0, 2, autopilot=expert, events=scripted_events({900: ["K_ESCAPE"]}), out=out, **SMALL)
    assert result["ended"] == "quit" and not result["finished"]
    assert result["laps_completed"] == 1 and result["pit_stops"] == 0
    assert 20.0 < result["lap_times_s"][0] < 45.0
    assert result["race_time_s"] == pytest.approx(36.0, abs=0.05)
    back = laps_csv.read_laps_csv(out)
    assert [r["lap"] for r in back["laps"]] == [1] and back["laps"][0]["pitted"] is False
    assert 0.0 < back["laps"][0]["fuel"] < 1.0 and 0.0 < back["laps"][0]["tire"] < 1.0


def test_keys_through_the_pygame_queue_box_request_and_escape(tmp_path):
    """Default events (pygame.event.get): Enter asks for a stop, Esc quits; the CSV exists with its header."""
    out = tmp_path / "laps.csv"
    count = [0]

    def keys():  # hold throttle; post Enter and then Esc to the real event queue
        count[0] += 1
        if count[0] == 3:
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RETURN))
        if count[0] == 30:
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_ESCAPE))
        return held("K_UP")

    result = play_mod.play(3, 3, keys=keys, out=out, **SMALL)
    assert result["ended"] == "quit" and result["box_pending"] is True and result["pit_stops"] == 0
    assert result["laps_completed"] == 0 and result["lap_times_s"] == []
    assert 0.5 < result["race_time_s"] < 2.0
    assert lines(out) == [HEADER]


def test_max_seconds_stops_the_race(tmp_path):
    out = tmp_path / "laps.csv"
    result = play_mod.play(3, 3, keys=lambda: held("K_UP", "K_LEFT"), events=lambda: [], max_seconds=1.0,
                           out=out, **SMALL)
    assert result["ended"] == "time" and not result["box_pending"]
    assert result["race_time_s"] == pytest.approx(1.0, abs=1e-3)
    assert lines(out) == [HEADER]


def test_key_mapping_and_steering_ramp():
    dt = 0.04
    steer, throttle, brake = play_mod.key_action(held("K_LEFT", "K_UP"), 0.0, dt)
    assert steer == pytest.approx(play_mod.STEER_RATE * dt) and throttle == 1.0 and brake == 0.0
    for _ in range(20):
        steer, *_ = play_mod.key_action(held("K_LEFT"), steer, dt)
    assert steer == 1.0  # positive steer turns left (the yaw grows)
    steer, throttle, brake = play_mod.key_action(held("K_LEFT", "K_RIGHT", "K_DOWN"), steer, dt)
    assert steer == pytest.approx(1.0 - play_mod.STEER_RATE * dt) and throttle == 0.0 and brake == 1.0
    for _ in range(20):
        steer, *_ = play_mod.key_action(held("K_d"), steer, dt)
    assert steer == -1.0


def _rows(*rows, header=HEADER):
    return "\n".join([header, *rows]) + "\n"


def test_read_laps_csv_round_trip(tmp_path):
    path = tmp_path / "laps.csv"
    rows = [{"lap": 1, "lap_time_s": 31.25, "fuel": 0.9, "tire": 0.95, "pitted": False, "race_time_s": 31.25},
            {"lap": 2, "lap_time_s": 44.5, "fuel": 1.0, "tire": 1.0, "pitted": True, "race_time_s": 75.75}]
    laps_csv.write_laps_csv(path, 7, rows)
    assert lines(path)[0] == HEADER and not list(tmp_path.glob(".*tmp"))
    assert laps_csv.read_laps_csv(path) == {"seed": 7, "laps": rows}
    path.write_text(_rows("7,1,31.2,0.9,0.95,0,31.2"), encoding="utf-8")  # written by hand: fine too
    assert laps_csv.read_laps_csv(path)["laps"][0]["lap_time_s"] == 31.2


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "empty"),
        (_rows(), "no laps"),
        (_rows("0,1,30,0.9,0.9,0", header="seed,lap,lap_time_s,fuel,tire,pitted"), "missing column"),
        (_rows("0,1,fast,0.9,0.9,0,30"), "not a number"),
        (_rows("0,1,30,0.9,0.9,0"), "too few"),
        (_rows("0,1,30,0.9,0.9,0,30", "1,2,30,0.8,0.8,0,60"), "several track seeds"),
        (_rows("0,2,30,0.9,0.9,0,30"), "count up"),
        (_rows("0,1.5,30,0.9,0.9,0,30"), "whole number"),
        (_rows("0,1,30,1.5,0.9,0,30"), "fuel must be in 0..1"),
        (_rows("0,1,30,0.9,0.9,2,30"), "pitted must be 0 or 1"),
        (_rows("0,1,-3,0.9,0.9,0,30"), "lap_time_s must be > 0"),
        (_rows("0,1,nan,0.9,0.9,0,30"), "not finite"),
    ],
)
def test_read_laps_csv_rejects_malformed_files(tmp_path, text, message):
    path = tmp_path / "laps.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=message):
        laps_csv.read_laps_csv(path)


def test_read_laps_csv_missing_file(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        laps_csv.read_laps_csv(tmp_path / "nope.csv")


def _args(out, **over):
    base = dict(seed=0, laps=3, out=str(out), force=False, scale=3, max_seconds=None, json=False)
    return argparse.Namespace(**(base | over))


def test_run_play_rejects_bad_input_before_starting(tmp_path, monkeypatch):
    def no_race(*a, **k):
        raise AssertionError("play() must not start on bad input")

    monkeypatch.setattr(play_mod, "play", no_race)
    existing = tmp_path / "laps.csv"
    existing.write_text("keep me\n")
    with pytest.raises(UsageError, match="exists; pass --force"):
        play_cli.run_play(_args(existing))
    assert existing.read_text() == "keep me\n"
    bad = [
        (_args(tmp_path / "no" / "such" / "laps.csv"), "does not exist"),
        (_args(tmp_path / "laps.txt"), "must be a .csv"),
        (_args(tmp_path / "new.csv", laps=0), "--laps"),
        (_args(tmp_path / "new.csv", scale=0), "--scale"),
        (_args(tmp_path / "new.csv", max_seconds=-1.0), "--max-seconds"),
    ]
    for args, message in bad:
        with pytest.raises(UsageError, match=message):
            play_cli.run_play(args)
    folder = tmp_path / "dir.csv"
    folder.mkdir()
    with pytest.raises(UsageError, match="is a folder"):
        play_cli.run_play(_args(folder, force=True))

    def missing():
        raise ImportError("No module named 'pygame'")

    monkeypatch.setattr(play_mod, "import_pygame", missing)
    with pytest.raises(UsageError, match=r"pip install -e '\.\[play\]'"):
        play_cli.run_play(_args(tmp_path / "new.csv"))


def test_run_play_passes_flags_and_prints_a_summary(tmp_path, monkeypatch, capsys):
    seen = {}

    def fake_play(seed, laps, **kw):
        seen.update(seed=seed, laps=laps, **kw)
        return {"seed": seed, "laps": laps, "laps_completed": 1, "lap_times_s": [31.5], "race_time_s": 40.0,
                "finished": False, "csv": str(kw["out"]), "pit_stops": 0, "box_pending": False, "ended": "quit"}

    monkeypatch.setattr(play_mod, "play", fake_play)
    existing = tmp_path / "laps.csv"
    existing.write_text(HEADER + "\n")
    result = play_cli.run_play(_args(existing, force=True, seed=5, laps=2, scale=2, max_seconds=10.0))
    assert seen == {"seed": 5, "laps": 2, "max_seconds": 10.0, "out": existing, "scale": 2}
    assert result["laps_completed"] == 1
    assert "best lap 0:31.50" in capsys.readouterr().out
    play_cli.run_play(_args(tmp_path / "quiet.csv", json=True))
    assert capsys.readouterr().out == ""
