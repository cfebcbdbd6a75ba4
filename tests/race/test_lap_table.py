"""The lap table the strategist plans over: the packaged measurement, its JSON form, and `jaxrace calibrate`."""

import json

import numpy as np
import pytest

from jaxrace import cli
from jaxrace.sim import strategy


def test_packaged_table_is_a_real_strategy_problem():
    table = strategy.default_lap_table()
    lap_time = np.asarray(table.lap_time)
    assert np.all(np.diff(lap_time, axis=1) < 0)  # every step fresher on the tire grid is faster
    assert lap_time[-1, 0] > 1.2 * lap_time[-1, -1]  # the cliff is real
    assert 10 * float(table.fuel_used[-1, -1]) > 1.0  # ten laps do not fit in one tank
    dp = strategy.dp_optimum(table, strategy.StrategyConfig())
    assert int(dp.stops) >= 1
    never = strategy.rollout(strategy.never_pit_policy, table, strategy.StrategyConfig())
    assert bool(never.dnf)


def test_dict_round_trip_and_bad_tables():
    table = strategy.default_lap_table()
    again = strategy.lap_table_from_dict(json.loads(json.dumps(strategy.lap_table_to_dict(table))))
    for name in strategy.TABLE_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(table, name)), np.asarray(getattr(again, name)))
    fields = strategy.lap_table_to_dict(table)
    with pytest.raises(ValueError, match="lacks"):
        strategy.lap_table_from_dict({k: v for k, v in fields.items() if k != "pit_loss"})
    with pytest.raises(ValueError, match="ascending"):
        strategy.lap_table_from_dict({**fields, "tire_grid": fields["tire_grid"][::-1]})


def test_calibrate_cli_writes_a_table_train_pit_reads(tmp_path, capsys):
    out = tmp_path / "table.json"
    argv = ["calibrate", "--tracks", "1", "--fuel-grid", "0.3,1", "--tire-grid", "0.3,1", "--out", str(out), "--json"]
    assert cli.main(argv) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["out"] == str(out)
    table = strategy.lap_table_from_dict(json.loads(out.read_text())["table"])
    assert np.asarray(table.lap_time).shape == (2, 2)
    assert float(table.lap_time[1, 0]) > float(table.lap_time[1, 1])  # worn is slower on this track too
    assert cli.main(argv) == 2  # refuses to overwrite without --force
    assert "--force" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        ["calibrate", "--fuel-grid", "1,0.5"],
        ["calibrate", "--tire-grid", "0.5"],
        ["calibrate", "--tire-grid", "a,b"],
        ["train", "pit", "--preset", "fast", "--table", "/no/such/table.json"],
    ],
)
def test_bad_table_input_exits_2(argv, tmp_path, capsys):
    assert cli.main([*argv, "--out", str(tmp_path / "x")]) == 2
    assert "error" in capsys.readouterr().err


def test_train_pit_rejects_a_file_that_is_not_a_table(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert cli.main(["train", "pit", "--preset", "fast", "--table", str(bad), "--out", str(tmp_path / "run")]) == 2
    assert "not a lap table" in capsys.readouterr().err
