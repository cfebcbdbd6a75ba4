"""The stint race fitted to lap tables: on tables the stint model itself wrote, the fit gives its terms back;
the stop and safety-car terms come from the race parameters; a missing compound is named."""

import numpy as np
import pytest

from jaxrace.errors import MeasurementError
from jaxrace.race import stint_fit
from jaxrace.sim.race import RaceParams
from jaxrace.sim.resources import COMPOUNDS, ResourceParams

FUEL = (0.05, 0.25, 0.5, 0.75, 1.0)
TIRE = (0.05, 0.15, 0.25, 0.4, 0.6, 0.8, 1.0)
TRUTH = dict(base=30.0, pace=(0.0, 0.5, 1.1), deg=(3.0, 2.0, 1.5), cliff=(0.25, 0.2, 0.15), cliff_s=6.0,
             fuel_mass=0.8, wear=(0.2, 0.1, 0.05), wear_fuel=0.4, fuel_per_lap=0.11, worn_fuel_per_lap=0.08)


def model_tables(noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    f, y = np.meshgrid(FUEL, TIRE, indexing="ij")
    tables = {}
    for c, name in enumerate(COMPOUNDS):
        ramp = np.maximum(TRUTH["cliff"][c] - y, 0) / TRUTH["cliff"][c]
        lap = (TRUTH["base"] + TRUTH["pace"][c] + TRUTH["deg"][c] * (1 - y) + TRUTH["cliff_s"] * ramp ** 2
               + TRUTH["fuel_mass"] * f + noise * rng.standard_normal(f.shape))
        tables[name] = {"table": {"fuel_grid": FUEL, "tire_grid": TIRE, "lap_time": lap.tolist(),
                                  "fuel_used": np.where(y >= stint_fit.RACING_TYRE, TRUTH["fuel_per_lap"],
                                                        TRUTH["worn_fuel_per_lap"]).tolist(),
                                  "tire_used": (TRUTH["wear"][c] * (1 + TRUTH["wear_fuel"] * f)).tolist(),
                                  "pit_loss": 2.5, "pit_time": 15.0}}
    return tables


def test_the_fit_gives_the_model_s_own_terms_back():
    race = RaceParams(pit_time=20.0, refuel_time=40.0, tyre_change_time=3.0, sc_rate=0.05, sc_stop_share=0.3)
    fit = stint_fit.fit(model_tables(), race, ResourceParams(), sc_lap_s=45.0)
    p = fit.params
    np.testing.assert_allclose(float(p.base_lap_s), TRUTH["base"], atol=1e-3)
    np.testing.assert_allclose(np.asarray(p.pace_s), TRUTH["pace"], atol=1e-3)
    np.testing.assert_allclose(np.asarray(p.deg_s), TRUTH["deg"], atol=1e-3)
    np.testing.assert_allclose(np.asarray(p.cliff), TRUTH["cliff"], atol=1e-6)
    np.testing.assert_allclose([float(p.cliff_s), float(p.fuel_mass_s)], [TRUTH["cliff_s"], TRUTH["fuel_mass"]],
                               atol=1e-3)
    np.testing.assert_allclose(np.asarray(p.wear_per_lap), TRUTH["wear"], rtol=1e-4)
    np.testing.assert_allclose(float(p.wear_fuel), TRUTH["wear_fuel"], rtol=1e-4)
    # a racing lap's fuel (fresh sets; the worn ones burn less), and the whole laps a tank holds with the reserve
    assert fit.fuel_per_lap == pytest.approx(TRUTH["fuel_per_lap"]) and max(fit.rms_s.values()) < 1e-3
    assert fit.tank_laps == 8  # 0.95 / 0.11 = 8.6
    # the stop and the safety car are the race's: lane = the stop + the lane's driving
    np.testing.assert_allclose([float(p.lane_loss_s), float(p.refuel_s), float(p.tyre_change_s)], [22.5, 40.0, 3.0])
    np.testing.assert_allclose([float(p.sc_lap_s), float(p.sc_rate), float(p.sc_stop_share)], [45.0, 0.05, 0.3],
                               rtol=1e-6)


def test_noise_shows_in_the_residuals_and_a_missing_compound_is_named():
    fit = stint_fit.fit(model_tables(noise=0.2), RaceParams(), ResourceParams(), sc_lap_s=45.0)
    assert 0.1 < np.mean(list(fit.rms_s.values())) < 0.3
    assert abs(float(fit.params.fuel_mass_s) - TRUTH["fuel_mass"]) < 0.3
    tables = model_tables()
    del tables["hard"]
    with pytest.raises(MeasurementError, match="hard"):
        stint_fit.fit(tables, RaceParams(), ResourceParams(), sc_lap_s=45.0)
    tables = model_tables()  # a driver that laps none of the soft grid: named, not a numpy error
    tables["soft"]["completed_fraction"] = np.zeros((len(FUEL), len(TIRE))).tolist()
    with pytest.raises(MeasurementError, match="soft"):
        stint_fit.fit(tables, RaceParams(), ResourceParams(), sc_lap_s=45.0)


def test_a_saved_fit_loads_as_a_race_with_its_tank_and_bad_files_are_refused(tmp_path, capsys):
    import json

    from jaxrace import cli
    from jaxrace.errors import ConfigError

    fit = stint_fit.fit(model_tables(), RaceParams(pit_time=20.0, refuel_time=40.0), ResourceParams(), sc_lap_s=45.0)
    path = tmp_path / "fit.json"
    path.write_text(json.dumps({"driver": "model", "race": {"pit_time": 20.0, "lap_sized_m": 870.0}, **fit.to_dict()}))
    assert stint_fit.load_fit_race(path) == {"pit_time": 20.0, "lap_sized_m": 870.0}
    config, params = stint_fit.load_fit(path)
    assert config.tank_laps == 8 and config.fuel_options == (0.5, 0.625, 0.75, 0.875, 1.0)
    np.testing.assert_allclose(np.asarray(params.pace_s), TRUTH["pace"], atol=1e-3)
    assert stint_fit.fuel_options_for(10) == (0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"tank_laps": 8, "params": {"pace_s": [0.0, -1.0, 1.0]}}))
    with pytest.raises(ConfigError, match="pace_s"):
        stint_fit.load_fit(bad)
    with pytest.raises(ConfigError, match="no stint fit"):
        stint_fit.load_fit(tmp_path / "none.json")
    out = tmp_path / "run"
    assert cli.main(["train", "pit", "--preset", "stints", "--stint-fit", str(bad), "--out", str(out)]) == 2
    assert "pace_s" in capsys.readouterr().err
    assert cli.main(["train", "pit", "--preset", "fast", "--stint-fit", str(path), "--out", str(out)]) == 2


def test_grid_points_no_track_completed_are_left_out_of_the_fit():
    tables = model_tables()
    lap = np.asarray(tables["soft"]["table"]["lap_time"])
    completed = np.ones(lap.shape)
    completed[:, :2] = 0.0  # the worn softs: the driver kept none on the road, the table holds a stand-in
    lap[:, :2] = 99.0
    tables["soft"]["table"]["lap_time"] = lap.tolist()
    tables["soft"]["completed_fraction"] = completed.tolist()
    fit = stint_fit.fit(tables, RaceParams(), ResourceParams(), sc_lap_s=45.0)
    np.testing.assert_allclose(np.asarray(fit.params.deg_s), TRUTH["deg"], atol=1e-3)
    assert max(fit.rms_s.values()) < 1e-3
