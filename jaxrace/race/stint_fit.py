"""The stint race (sim.stints) fitted to the full environment: one lap table per tyre compound, measured with
the scripted expert or a driver export (race.lap_table), and the stint model's lap-time, wear and fuel terms
fitted to them by least squares; the stop and safety-car terms come from the full env's race parameters.

The stint model is simpler than the physics it stands for, so the fit says how far it is off (RMS and worst
residual per compound). Two shapes differ on purpose:
- the physics' cliff is a steep sigmoid at a tyre level; the model's is a quadratic ramp below its cliff level.
  The ramp's level is chosen per compound from a few candidates around the physical one, by residual;
- a safety-car lap is timed as the expert's speed plan capped one m/s under the delta (what the expert drives),
  and uses half a green lap's fuel and wear in the model (its lattice needs that), whatever the car really used.
The full env's safety car comes at most once a race; the stint race's may come again after one ends. At the
rates used here that changes little, but the model's expectimax plans for it.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxrace.errors import ConfigError, MeasurementError
from jaxrace.race import lap_table as lap_tables
from jaxrace.sim import expert, stints
from jaxrace.sim import track as track_lib
from jaxrace.sim.env import EnvConfig, RaceEnv
from jaxrace.sim.resources import COMPOUNDS

CLIFF_OFFSETS = (-0.05, 0.0, 0.05, 0.1, 0.15)  # candidate model cliff levels around the physical one
# The stint race's full env sizes the tank and the tyres per lap (sim.race.RaceParams.lap_sized_m) of a circuit
# of the generator's mean length, so its tank holds the same laps on every track; the model's tank is the laps
# a tank holds with FUEL_RESERVE left over, as the tracks and the driving burn a few per cent apart.
LAP_SIZED_M = 870.0
FUEL_RESERVE = 0.05
# The race a fit is measured and priced in: the stint race's default stops (a 20 s stop + the lane's driving,
# 42 s a tank refuelling, 4 s for the tyres, so a stop's cost grows with the fuel added), its safety cars, and
# the tank sized per lap. Measured without the safety car and with free service (the stops are priced in `fit`).
FIT_RACE = {"pit_time": 20.0, "refuel_time": 42.0, "tyre_change_time": 4.0, "sc_rate": 0.058, "sc_stop_share": 0.3,
            "lap_sized_m": LAP_SIZED_M}
RACING_TYRE = 0.6  # the model's fuel a lap: laps on sets at least this fresh, as a race is driven (worn sets
# are slower and burn less: over the whole grid the mean is ~15 % under a racing lap's)


def measure_compounds(fuel_grid=lap_tables.DEFAULT_FUEL, tire_grid=lap_tables.DEFAULT_TIRE, *, tracks: int = 8,
                      seed: int = 1000, driver=None, race_overrides: dict | None = None) -> dict:
    """{compound: the `jaxrace calibrate` report of its lap table} (every compound on the same tracks). Measure
    in a race without a safety car and with free service (refuel_time, tyre_change_time 0): the table's
    pit-lane loss is then the lane's driving alone, and `fit` prices the stop."""
    return {c: lap_tables.measure_table(fuel_grid, tire_grid, tracks=tracks, seed=seed, driver=driver, compound=c,
                                        race_overrides=race_overrides)
            for c in COMPOUNDS}


def sc_lap_seconds(*, tracks: int = 8, seed: int = 1000, race_overrides: dict | None = None) -> float:
    """Mean over the tracks of a lap at the expert's speed plan capped 1 m/s under the delta (what it drives
    under a safety car; sim.expert)."""
    env = RaceEnv(EnvConfig())
    params = env.default_params(**(race_overrides or {}))
    pool = track_lib.generate_pool(jax.random.PRNGKey(seed), tracks, env.config.track)
    cap = params.race.sc_delta_speed - 1.0

    def one(track):
        v = expert.speed_profile(track, params)  # (N,) at evenly spaced centreline points
        return jnp.sum((track.length / v.shape[0]) / jnp.minimum(v, cap))

    return float(jnp.mean(jax.jit(jax.vmap(one))(pool)))


@dataclasses.dataclass(frozen=True)
class StintFit:
    params: stints.StintParams
    tank_laps: int  # green laps on a full tank (StintConfig.tank_laps): whole laps that leave FUEL_RESERVE
    fuel_per_lap: float  # measured, mean over the completed grid points of every compound on racing sets
    rms_s: dict  # compound -> RMS lap-time residual of the fit (s)
    worst_s: dict  # compound -> largest |residual| (s)

    def to_dict(self) -> dict:
        fields = {f.name: np.asarray(getattr(self.params, f.name)).round(4).tolist()
                  for f in dataclasses.fields(self.params)}
        return {"params": fields, "tank_laps": self.tank_laps, "fuel_per_lap": round(self.fuel_per_lap, 4),
                "rms_s": self.rms_s, "worst_s": self.worst_s}


def fit(tables: dict, race, resources, sc_lap_s: float, sc_rate: float | None = None) -> StintFit:
    """StintParams from per-compound lap tables (measure_compounds' reports) and the full env's race and
    resource parameters (sim.race.RaceParams, sim.resources.ResourceParams)."""
    missing = [c for c in COMPOUNDS if c not in tables]
    if missing:
        raise MeasurementError(f"the stint fit needs a lap table for every compound, missing {missing}")
    grids = [tables[c]["table"] for c in COMPOUNDS]
    fuel = np.asarray(grids[0]["fuel_grid"], np.float64)
    tire = np.asarray(grids[0]["tire_grid"], np.float64)
    f, y = np.meshgrid(fuel, tire, indexing="ij")
    laps = [np.asarray(g["lap_time"], np.float64) for g in grids]
    physical_cliff = [resources.cliff_at + s for s in resources.compound_cliff_shift]

    def design(cliffs):
        """Rows per (compound, fuel, tire): [one-hot intercepts (3), one-hot (1 - y) (3), ramp^2, fuel]."""
        rows = []
        for c in range(len(COMPOUNDS)):
            ramp = np.maximum(cliffs[c] - y, 0.0) / cliffs[c]
            block = np.zeros(f.shape + (8,))
            block[..., c] = 1.0
            block[..., 3 + c] = 1.0 - y
            block[..., 6] = ramp ** 2
            block[..., 7] = f
            rows.append(block.reshape(-1, 8))
        return np.concatenate(rows)

    target = np.concatenate([lap.reshape(-1) for lap in laps])
    # grid points no track completed (a worn soft the driver cannot keep on the road) carry a stand-in lap time:
    # the fit leaves them out
    done = np.concatenate([np.asarray(tables[c].get("completed_fraction", np.ones(f.shape)), np.float64).reshape(-1)
                           for c in COMPOUNDS]) > 0
    empty = [c for c, block in zip(COMPOUNDS, done.reshape(len(COMPOUNDS), -1)) if block.sum() < 3]
    if empty:  # a line per compound needs points: a driver that laps none of a compound's grid has no table
        raise MeasurementError(f"the stint fit needs completed grid laps on every compound; the driver completed "
                               f"fewer than 3 on {empty}")
    best = None
    for offsets in np.array(np.meshgrid(*[CLIFF_OFFSETS] * len(COMPOUNDS))).T.reshape(-1, len(COMPOUNDS)):
        cliffs = np.clip(np.asarray(physical_cliff) + offsets, 0.05, 0.9)
        a = design(cliffs)
        coef, *_ = np.linalg.lstsq(a[done], target[done], rcond=None)
        coef[3:] = np.maximum(coef[3:], 0.0)  # the model's slopes are >= 0; refit the intercepts under them
        coef[:3] = np.linalg.lstsq(a[done, :3], target[done] - a[done, 3:] @ coef[3:], rcond=None)[0]
        error = float(np.sum((a[done] @ coef - target[done]) ** 2))
        if best is None or error < best[0]:
            best = (error, cliffs, coef, a @ coef - target)
    _, cliffs, coef, residual = best
    residual = np.where(done, residual, 0.0).reshape(len(COMPOUNDS), -1)

    base = float(coef[:3].min())
    fuel_used = np.stack([np.asarray(g["fuel_used"], np.float64) for g in grids])
    tire_used = np.stack([np.asarray(g["tire_used"], np.float64) for g in grids])
    counted = done.reshape((len(COMPOUNDS),) + f.shape)
    racing = counted & (y >= RACING_TYRE)[None]
    fuel_per_lap = float(fuel_used[racing if racing.any() else counted].mean())
    wear, slopes = [], []
    for c in range(len(COMPOUNDS)):  # wear per lap = w_c (1 + wear_fuel f): a line in f per compound
        slope, intercept = np.polyfit(f[counted[c]], tire_used[c][counted[c]], 1)
        wear.append(max(intercept, 1e-4))
        slopes.append(slope / max(intercept, 1e-4))
    params = stints.default_params(
        base_lap_s=base, pace_s=tuple(float(x) - base for x in coef[:3]), deg_s=tuple(float(x) for x in coef[3:6]),
        cliff=tuple(float(x) for x in cliffs), cliff_s=float(coef[6]), fuel_mass_s=float(coef[7]),
        wear_per_lap=tuple(float(x) for x in wear), wear_fuel=float(max(np.mean(slopes), 0.0)),
        lane_loss_s=float(race.pit_time) + float(grids[1]["pit_loss"]), refuel_s=float(race.refuel_time),
        tyre_change_s=float(race.tyre_change_time), sc_stop_share=float(race.sc_stop_share),
        sc_lap_s=float(sc_lap_s), sc_rate=float(race.sc_rate if sc_rate is None else sc_rate))
    counted = counted.reshape(len(COMPOUNDS), -1)
    rms = {c: round(float(np.sqrt(np.sum(residual[i] ** 2) / max(counted[i].sum(), 1))), 3)
           for i, c in enumerate(COMPOUNDS)}
    worst = {c: round(float(np.max(np.abs(residual[i]))), 3) for i, c in enumerate(COMPOUNDS)}
    return StintFit(params, max(1, int(np.floor((1.0 - FUEL_RESERVE) / fuel_per_lap))), fuel_per_lap, rms, worst)


def fuel_options_for(tank_laps: int) -> tuple:
    """Fills of whole laps' fuel from half a tank up to full (the default race's five for an 8-lap tank)."""
    return tuple(k / tank_laps for k in range(-(-tank_laps // 2), tank_laps + 1))


def load_fit(path, config: stints.StintConfig | None = None) -> tuple[stints.StintConfig, stints.StintParams]:
    """(StintConfig, StintParams) of a fit.json (experiments/stint_fit.py): `config` (default StintConfig())
    with the fitted tank and its fills, and the fitted params. A file that is not a fit raises ConfigError."""
    import json
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no stint fit {path}")
    try:
        saved = json.loads(path.read_text())
        tank = int(saved["tank_laps"])
        params = stints.params_from_dict(saved["params"])
    except (ValueError, KeyError, TypeError) as err:  # JSONDecodeError is a ValueError
        raise ConfigError(f"{path} is not a stint fit: {err}") from None
    config = stints.StintConfig() if config is None else config
    return dataclasses.replace(config, tank_laps=tank, fuel_options=fuel_options_for(tank)), params


def load_fit_race(path) -> dict:
    """The full env's RaceParams fields a fit.json was measured and priced in (its "race"; {} if it has none):
    what the strategist's race on track (race.stint_report.env_race) keeps."""
    import json
    from pathlib import Path

    try:
        race = json.loads(Path(path).read_text()).get("race") or {}
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path} is not a stint fit: {err}") from None
    if not isinstance(race, dict):
        raise ConfigError(f"{path}: the fit's race must be a mapping of RaceParams fields, got {race!r}")
    return race


def measure_and_fit(driver=None, *, tracks: int = 8, seed: int = 1000, tables: dict | None = None,
                    sc_lap_s: float | None = None) -> tuple[dict, dict]:
    """(report, tables): the per-compound lap tables of `driver` (an export stem or path; None: the scripted
    expert) measured in FIT_RACE on `tracks` tracks of the pool `seed`, and the fit of them. report is what
    fit.json holds (load_fit, load_fit_race read it). tables / sc_lap_s: refit ones measured before."""
    import time

    from jaxrace.sim.env import EnvConfig, RaceEnv

    start = time.perf_counter()
    sized = {"lap_sized_m": FIT_RACE["lap_sized_m"]}
    if tables is None:
        tables = measure_compounds(tracks=tracks, seed=seed, driver=driver, race_overrides=sized)
    if sc_lap_s is None:
        sc_lap_s = sc_lap_seconds(tracks=tracks, seed=seed)
    params = RaceEnv(EnvConfig()).default_params(**FIT_RACE)
    result = fit(tables, params.race, params.resources, sc_lap_s)
    report = {"driver": str(driver) if driver is not None else "expert", "tracks": tracks, "seed": seed,
              "race": dict(FIT_RACE), "sc_lap_s": sc_lap_s, **result.to_dict(), "wall_s": time.perf_counter() - start}
    return report, tables


def write_fit(out, report: dict, tables: dict) -> None:
    """OUT/fit.json and OUT/table_<compound>.json."""
    import json
    from pathlib import Path

    from jaxrace.io.files import atomic_write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for c, table in tables.items():
        atomic_write_text(out / f"table_{c}.json", json.dumps(table, indent=1) + "\n")
    atomic_write_text(out / "fit.json", json.dumps(report, indent=1) + "\n")
