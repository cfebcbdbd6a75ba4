"""The pit wall: a race in the full env read in the stint race's terms (sim.stints), so a stint strategist, the
expectimax policy or a race engineer's plan (sim.stint_references) decides the stops of a car on track.

What the wall keeps per car, line to line: the half-laps on the current set (2 a green lap, 1 under the safety
car, as the stint lattice counts them; 0 again after a stop, which is served in the pit section before the
line), the compounds driven, the set the lap started on, and the fuel a green lap takes on this track (the
mean of the green laps without a stop so far, as a pit wall measures it, plus FUEL_MARGIN; the model's
1 / tank_laps until one is driven).
The wall counts fuel in laps of the track, as a race engineer does: a track or a driver that burns 10 % more
than the model's lap is read as 10 % less fuel, and a fill "for 7 laps" puts in 7 of this track's laps. So the
lattice index stays right and an open-loop plan's stints hold on every track. At each decision point it gives
- the 13 features a stint strategist reads (stints.observe), from the car's real fuel (in laps) and tyre level;
- a StintState on the lattice (fuel rounded to quanta), for policies that read the state (expectimax, plans).
An action is turned into the env's service columns: box, the compound to fit and the level to fill to.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from jaxrace.sim import stints
from jaxrace.sim.resources import COMPOUNDS
from jaxrace.sim.stints import StintConfig, StintState


@struct.dataclass
class Wall:
    age: jax.Array  # (C,) int32 half-laps on the set at the start of the current lap
    used: jax.Array  # (C,) int32 bit mask of compounds driven on completed laps
    lap_compound: jax.Array  # (C,) int32 the set the current lap started on
    served: jax.Array  # (C,) bool a stop was served in the current lap
    burnt: jax.Array  # (C,) fuel burnt on the measured green laps
    measured: jax.Array  # (C,) int32 how many
    start_fuel: jax.Array  # (C,) fuel at the start of the current lap
    nominal: jax.Array  # () the model's green lap, 1 / tank_laps

    @property
    def lap_fuel(self) -> jax.Array:
        """(C,) tank fraction to count a green lap of this track as."""
        mean = self.burnt / jnp.maximum(self.measured, 1)
        return jnp.where(self.measured > 0, mean * (1.0 + FUEL_MARGIN), self.nominal)


MIN_LAP_FUEL = 0.01  # a lap that burnt less (a car stopped, a measurement cut short) is not a lap's fuel
# Laps burn a few per cent apart (track 1000's green laps: 0.101-0.117 of a tank around 0.109), and a stint is
# counted in mean laps: the margin keeps a fill "for k laps" from running dry on the last of them.
FUEL_MARGIN = 0.03


# Base laps a lap may take in the full env: a lap at the delta, a slow set past its cliff and a stop fit in it.
LAP_ALLOWANCE = 3.0


def max_decisions(race_laps: int, base_lap_s: float, repeat: int, dt: float = 0.02) -> int:
    """Decisions (of `repeat` physics steps of dt) a stint race of race_laps may take on track."""
    return int(math.ceil(race_laps * LAP_ALLOWANCE * float(base_lap_s) / (dt * repeat)))


def start(res, stint: StintConfig) -> Wall:
    zeros = jnp.zeros_like(res.compound, jnp.int32)
    return Wall(age=zeros, used=zeros, lap_compound=res.compound.astype(jnp.int32), served=zeros.astype(bool),
                burnt=jnp.zeros(res.fuel.shape, jnp.float32), measured=zeros, start_fuel=res.fuel.astype(jnp.float32),
                nominal=jnp.asarray(1.0 / stint.tank_laps, jnp.float32))


def sc_ages(race, laps: int) -> jax.Array:
    """(C, laps) int32: each lap's safety-car age (laps it has been out, counting this one; 0 = green)."""
    k = jnp.arange(laps)[None, :]
    start, end = race.sc_start[:, None], race.sc_end[:, None]
    return jnp.where((k >= start) & (k < end), k - start + 1, 0).astype(jnp.int32)


def update(wall: Wall, state, info, live) -> Wall:
    """After a decision's steps: a stop resets the set at the line, a completed lap adds its half-laps."""
    served = wall.served | (info["pit_served"] & live)
    done = info["lap_completed"] & live
    k = state.race.laps_done - 1  # the lap just completed
    under = (k >= state.race.sc_start) & (k < state.race.sc_end)
    need = stints.lap_need(under)
    burnt = wall.start_fuel - state.res.fuel
    measured = done & ~served & ~under & (burnt > MIN_LAP_FUEL)
    return Wall(
        age=jnp.where(done, jnp.where(served, 0, wall.age + need), wall.age),
        used=jnp.where(done, wall.used | (1 << wall.lap_compound), wall.used),
        lap_compound=jnp.where(done, state.res.compound.astype(jnp.int32), wall.lap_compound),
        served=jnp.where(done, False, served),
        burnt=wall.burnt + jnp.where(measured, burnt, 0.0),
        measured=wall.measured + measured.astype(jnp.int32),
        start_fuel=jnp.where(done, state.res.fuel, wall.start_fuel),
        nominal=wall.nominal,
    )


def view(state, wall: Wall, stint: StintConfig):
    """(obs (C, 13), StintState with a leading car axis) at the decision point of the current lap."""
    n, q = stint.race_laps, stint.fuel_quanta
    race, res = state.race, state.res
    k = jnp.clip(race.laps_done, 0, n - 1)
    ages = sc_ages(race, n)
    sc_age = jnp.take_along_axis(ages, k[:, None], axis=1)[:, 0]
    sc = sc_age > 0
    need = stints.lap_need(sc)
    laps_after = n - 1 - race.laps_done
    fuel_laps = res.fuel / wall.lap_fuel  # green laps of this track the car carries
    cover = jnp.where(laps_after > 0, fuel_laps / jnp.maximum(laps_after, 1), 1.0)
    bits = jnp.arange(len(COMPOUNDS))
    obs = jnp.concatenate([
        jnp.stack([jnp.minimum(fuel_laps / stint.tank_laps, 1.0), res.tire, (n - race.laps_done) / n], axis=-1),
        (res.compound[:, None] == bits).astype(jnp.float32),
        ((wall.used[:, None] >> bits) & 1).astype(jnp.float32),
        jnp.stack([sc.astype(jnp.float32), sc_age / stint.sc_length[1], jnp.zeros_like(res.fuel),
                   jnp.minimum(cover, 1.0)], axis=-1),
    ], axis=-1).astype(jnp.float32)
    fuel_q = jnp.clip(jnp.round(2.0 * fuel_laps).astype(jnp.int32) + need, 0, q)  # at lap start, on the lattice
    cars = res.fuel.shape[0]
    zero = jnp.zeros((cars,), jnp.int32)
    lattice = StintState(lap=race.laps_done.astype(jnp.int32), on_grid=jnp.zeros((cars,), bool), fuel=fuel_q,
                         age=wall.age, compound=res.compound.astype(jnp.int32), used=wall.used,
                         race_time=jnp.zeros((cars,), jnp.float32), stops=race.pit_stops.astype(jnp.int32),
                         sc_stops=zero, dnf=jnp.zeros((cars,), bool), dq=jnp.zeros((cars,), bool),
                         sc_mask=ages > 0, sc_laps=ages)
    return obs, lattice


def grid_view(state, stint: StintConfig):
    """(obs, StintState) of the grid decision (the start set and load), per car."""
    ages = sc_ages(state.race, stint.race_laps)
    cars = ages.shape[0]
    lattice = jax.vmap(stints.start_state)(ages)
    obs = jnp.zeros((cars, stint.obs_dim), jnp.float32).at[:, 2].set(1.0).at[:, 11].set(1.0)
    return obs, lattice


def service(action, stint: StintConfig, wall: Wall | None = None):
    """(box (C,) bool, compound (C,) int32, fill level (C,)) of stint actions (C,): a fill of k quanta (half-laps)
    is k / 2 of this track's green laps of fuel (wall None, the grid: the model's), at most a full tank."""
    box, compound, fill = stints.decode_action(action, stint)
    if wall is None:
        return box, compound, fill / stint.fuel_quanta
    return box, compound, jnp.minimum(0.5 * fill * wall.lap_fuel, 1.0)
