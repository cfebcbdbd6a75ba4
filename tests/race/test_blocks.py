"""Races in fixed blocks: the same numbers for a race whatever else is raced beside it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.race import blocks, evaluate
from jaxrace.sim.track import TrackConfig


def test_in_blocks_gives_every_race_its_row_and_calls_back_per_block():
    program = jax.jit(jax.vmap(lambda x, scale: {"twice": x["a"] * scale, "sum": x["a"] + x["b"].sum()},
                               in_axes=(0, None)))
    races = {"a": np.arange(7.0), "b": np.arange(14.0).reshape(7, 2)}
    seen = []
    out = blocks.in_blocks(program, races, 2.0, block=3, on_block=lambda done, total: seen.append((done, total)))
    np.testing.assert_array_equal(out["twice"], 2.0 * races["a"])
    np.testing.assert_array_equal(out["sum"], races["a"] + races["b"].sum(axis=1))
    assert seen == [(1, 3), (2, 3), (3, 3)]


def test_in_blocks_rejects_ragged_or_empty_input():
    program = jax.jit(jax.vmap(lambda x: x))
    with pytest.raises(ValueError, match="same leading size"):
        blocks.in_blocks(program, (np.zeros(3), np.zeros(4)))
    with pytest.raises(ValueError, match="no races"):
        blocks.in_blocks(program, np.zeros(0))


def test_track_by_entry_is_track_major_and_comes_back():
    per_track, per_cell = blocks.track_by_entry((np.array([10, 20]),), np.arange(6).reshape(2, 3))
    np.testing.assert_array_equal(per_track[0], [10, 10, 10, 20, 20, 20])
    np.testing.assert_array_equal(per_cell, np.arange(6))
    np.testing.assert_array_equal(blocks.by_track_and_entry(per_cell, 2), np.arange(6).reshape(2, 3))


def test_a_held_out_track_is_the_same_alone_and_among_others():
    """vmapped, the generator's FFT smoothing moves the centreline by ~0.1 mm with the batch size."""
    cfg = TrackConfig()
    alone = evaluate.raced_track(1000, cfg)
    among = evaluate.held_out_tracks(list(range(2000, 2031)) + [1000], cfg)  # the last lane of a block
    for a, b in zip(jax.tree_util.tree_leaves(alone), jax.tree_util.tree_leaves(among)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[-1])
    # the traceable generator is the same track, up to those last bits
    np.testing.assert_allclose(np.asarray(jax.jit(evaluate.held_out_track, static_argnums=1)(1000, cfg).xy),
                               np.asarray(alone.xy), atol=1e-3)
    assert isinstance(among.xy, jnp.ndarray) and among.xy.shape[0] == 32


def test_a_race_is_the_same_in_every_place_of_a_block():
    """One expert race copied into all 32 places of a block. Without the block's tail (BLOCK_TAIL = 0) the
    vectorised loops leave the last lanes to a scalar epilogue, which rounds otherwise: on an AVX-512 host the
    last 8 places differed here (experiments/results/race_blocks/)."""
    from jaxrace.race import report
    from jaxrace.race.full_race import PitStrategy
    from jaxrace.sim import strategy

    table = strategy.default_lap_table()
    entry = report.Entry(report.Kind.EXPERT, "expert", "expert", PitStrategy.never(3))
    log = report.race_entries([entry], [1002] * blocks.RACE_BLOCK, track_cfg=TrackConfig(), mode="physical",
                              laps=3, driver_table=table, expert_table=table)["expert"]
    differ = [i for i in range(blocks.RACE_BLOCK)
              if any(not np.array_equal(x[i], x[0]) for x in jax.tree_util.tree_leaves(log))]
    assert differ == []
