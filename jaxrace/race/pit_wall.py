"""The pit wall: a race in the full env read in the stint race's terms (sim.stints), so a stint strategist, the
expectimax policy or a race engineer's plan (sim.stint_references) decides the stops of a car on track.

What the wall keeps per car, line to line: the half-laps on the current set (2 a green lap, 1 under the safety
car, as the stint lattice counts them; 0 again after a stop, which is served in the pit section before the
line), the compounds driven, and the set the lap started on. At each decision point it gives
- the 13 features a stint strategist reads (stints.observe), from the car's real fuel and tyre levels;
- a StintState on the lattice (fuel rounded to quanta), for policies that read the state (expectimax, plans).
An action is turned into the env's service columns: box, the compound to fit and the level to fill to.
"""

from __future__ import annotations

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


def start(res) -> Wall:
    zeros = jnp.zeros_like(res.compound, jnp.int32)
    return Wall(age=zeros, used=zeros, lap_compound=res.compound.astype(jnp.int32), served=zeros.astype(bool))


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
    return Wall(
        age=jnp.where(done, jnp.where(served, 0, wall.age + need), wall.age),
        used=jnp.where(done, wall.used | (1 << wall.lap_compound), wall.used),
        lap_compound=jnp.where(done, state.res.compound.astype(jnp.int32), wall.lap_compound),
        served=jnp.where(done, False, served),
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
    cover = jnp.where(laps_after > 0, res.fuel * stint.tank_laps / jnp.maximum(laps_after, 1), 1.0)
    bits = jnp.arange(len(COMPOUNDS))
    obs = jnp.concatenate([
        jnp.stack([res.fuel, res.tire, (n - race.laps_done) / n], axis=-1),
        (res.compound[:, None] == bits).astype(jnp.float32),
        ((wall.used[:, None] >> bits) & 1).astype(jnp.float32),
        jnp.stack([sc.astype(jnp.float32), sc_age / stint.sc_length[1], jnp.zeros_like(res.fuel),
                   jnp.minimum(cover, 1.0)], axis=-1),
    ], axis=-1).astype(jnp.float32)
    fuel_q = jnp.clip(jnp.round(res.fuel * q).astype(jnp.int32) + need, 0, q)  # at lap start, on the lattice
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


def service(action, stint: StintConfig):
    """(box (C,) bool, compound (C,) int32, fill level (C,)) of stint actions (C,)."""
    box, compound, fill = stints.decode_action(action, stint)
    return box, compound, fill / stint.fuel_quanta
