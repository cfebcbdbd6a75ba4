"""`train all`'s report keeps the wall time of every stage (make train's budget, stage by stage)."""

import pytest

from jaxrace.cli.run_report import run_report_markdown
from jaxrace.pipeline import train_all


def test_a_stage_is_timed_even_when_it_fails():
    stages = {}
    with train_all._timed(stages, "driver"):
        pass
    with pytest.raises(RuntimeError), train_all._timed(stages, "lap_table"):
        raise RuntimeError("no table")
    assert list(stages) == ["driver", "lap_table"] and all(s >= 0 for s in stages.values())


def test_the_report_says_how_long_each_stage_took():
    race = {"completion_rate": 1.0, "crashes": 0, "tracks": 20, "laps_per_race": 3, "mean_lap_time_s": 31.0,
            "limit_lap_time_s": 26.0, "lap_time_ratio": 1.19}
    driver = {"updates": 10, "decisions": 20480, "action_repeat": 4, "decisions_per_s": 2000.0, "compile_s": 1.0,
              "train_s": 10.0, "race": race | {"seeds": [1000, 1019]}}
    pit = {"t_total": {"learned": 300.0, "dp_optimal": 300.0, "best_threshold": 301.0, "never_pit": 310.0},
           "gap_to_dp": 0.0, "plans": {"dp_optimal": [0] * 10}}
    text = run_report_markdown({"driver": driver, "lap_table": "expert", "pit": pit,
                                "stage_wall_s": {"driver": 1800.0, "lap_table": 120.0, "pit": 60.0}})
    assert "Wall time by stage: driver 30.0 min, lap_table 2.0 min, pit 1.0 min (total 33.0 min)" in text
