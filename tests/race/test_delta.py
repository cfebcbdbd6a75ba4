"""The committed racing driver under a safety car: it keeps to the delta (the seconds above it are counted by
the env, sim.race), slows to it as the expert does, and races on after it; and the check's bad input."""

from pathlib import Path

import pytest

from jaxrace import cli
from jaxrace.errors import ConfigError
from jaxrace.race.evaluate import delta_check

RACING = Path(__file__).resolve().parents[2] / "experiments" / "pretrained" / "racing" / "driver"


def test_the_racing_driver_keeps_to_the_delta_under_a_safety_car():
    report = delta_check(RACING, [1000, 1003], laps=3, sc_lap=1)
    assert report["crashes"] == 0 and report["sc_laps_completed"] == 2
    # the delta applies from 150 m into the lap: a few tenths above it while braking down to it, no more
    assert report["violation_s_per_sc_lap"] < 1.0, report["per_track"]
    # at the delta the lap is slow, as slow as the expert's within a few per cent; after it the driver races
    assert report["sc_lap_time_s"] == pytest.approx(report["expert_sc_lap_time_s"], rel=0.05)
    green = [laps[2] for laps in report["per_track"]["lap_times_s"]]
    under = [laps[1] for laps in report["per_track"]["lap_times_s"]]
    assert all(0 < g < u for g, u in zip(green, under))


def test_the_delta_check_names_its_bad_input(capsys):
    with pytest.raises(ConfigError, match="safety car's lap"):
        delta_check(RACING, [1000], laps=2, sc_lap=2)
    assert cli.main(["race", "--driver", str(RACING) + ".npz", "--safety-car", "--laps", "1"]) == 2
    assert "--laps 2 or more" in capsys.readouterr().err
