"""Track generator: determinism, fixed shapes, geometry that never folds or touches itself."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.sim import track as tracks

CFG = tracks.TrackConfig()
KEYS = 96


@pytest.fixture(scope="module")
def pool():
    return jax.jit(tracks.generate_pool, static_argnums=(1, 2))(jax.random.PRNGKey(7), KEYS, CFG)


def test_same_key_same_track_and_different_keys_differ():
    gen = jax.jit(tracks.generate, static_argnums=1)
    a, b = gen(jax.random.PRNGKey(3), CFG), gen(jax.random.PRNGKey(3), CFG)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c = gen(jax.random.PRNGKey(4), CFG)
    assert not np.allclose(np.asarray(a.xy), np.asarray(c.xy))


def test_fixed_shapes(pool):
    n = CFG.num_points
    assert pool.xy.shape == (KEYS, n, 2)
    for name in ("heading", "curvature", "s", "half_width", "friction"):
        assert getattr(pool, name).shape == (KEYS, n)
    assert pool.length.shape == (KEYS,)
    assert pool.obstacles.shape == (KEYS, 0, 3)


def test_every_track_valid_and_never_self_intersecting(pool):
    """Checked independently of the generator's own test: road edges never overlap."""
    assert bool(np.all(np.asarray(pool.valid)))
    xy, s, length = np.asarray(pool.xy), np.asarray(pool.s), np.asarray(pool.length)
    hw = CFG.half_width
    for k in range(KEYS):
        d = np.linalg.norm(xy[k][:, None] - xy[k][None], axis=-1)
        arc = np.abs(s[k][:, None] - s[k][None])
        arc = np.minimum(arc, length[k] - arc)
        far = arc > np.pi * 2 * hw  # beyond any corner's own footprint
        assert d[far].min() > 2 * hw, f"track {k}: two parts of the road overlap"
        # the inner road edge never folds: corner radius exceeds the half width
        assert np.abs(np.asarray(pool.curvature[k])).max() < 1 / hw
        # closed and uniformly sampled
        seg = np.linalg.norm(np.roll(xy[k], -1, axis=0) - xy[k], axis=-1)
        assert seg.max() < 1.1 * seg.mean() and seg.min() > 0.9 * seg.mean()


def test_has_straights_and_sharp_turns(pool):
    radius = 1.0 / np.maximum(np.abs(np.asarray(pool.curvature)), 1e-9)
    # most tracks have a corner tighter than 30 m and a good share of near-straight road
    assert np.mean(radius.min(axis=1) < 30.0) > 0.8
    assert np.mean(radius > 150.0) > 0.2


def test_pit_section_sits_before_the_line_on_a_straight(pool):
    L = np.asarray(pool.length)
    ps, pe, pb = np.asarray(pool.pit_start), np.asarray(pool.pit_end), np.asarray(pool.pit_box)
    np.testing.assert_allclose(L - pe, CFG.pit_gap, rtol=1e-5)
    np.testing.assert_allclose(pe - ps, CFG.pit_length, rtol=1e-5)
    assert np.all((ps < pb) & (pb < pe))
    s, curv = np.asarray(pool.s), np.abs(np.asarray(pool.curvature))
    in_pit = (s >= ps[:, None]) & (s <= pe[:, None])
    mean_pit_curv = (curv * in_pit).sum(1) / in_pit.sum(1)
    assert np.median(mean_pit_curv) < np.median(curv.mean(1))


def test_friction_zones_and_obstacles_when_enabled():
    cfg = dataclasses.replace(CFG, num_friction_zones=2, num_obstacles=3)
    t = jax.jit(tracks.generate, static_argnums=1)(jax.random.PRNGKey(1), cfg)
    f = np.asarray(t.friction)
    assert f.min() < 0.8 and f.max() == 1.0 and f.min() >= 0.45
    assert t.obstacles.shape == (3, 3)
    s, lat, _, _ = jax.vmap(tracks.project, (None, 0))(t, t.obstacles[:, :2])
    assert np.all(np.abs(np.asarray(lat)) < CFG.half_width)


def test_projection_recovers_arc_length_and_offset():
    t = jax.jit(tracks.generate, static_argnums=1)(jax.random.PRNGKey(5), CFG)
    s_query = jnp.linspace(0.0, float(t.length) - 1.0, 50)
    xy, heading, _ = tracks.point_at(t, s_query)
    offset = 3.0
    normal = jnp.stack([-jnp.sin(heading), jnp.cos(heading)], axis=-1)
    s, lat, _, _ = jax.vmap(tracks.project, (None, 0))(t, xy + offset * normal)
    err = (np.asarray(s) - np.asarray(s_query) + float(t.length) / 2) % float(t.length) - float(t.length) / 2
    assert np.abs(err).max() < 1.5
    np.testing.assert_allclose(np.asarray(lat), offset, atol=0.3)


def test_bad_config_raises_naming_the_field():
    with pytest.raises(ValueError, match="half_width"):
        tracks.TrackConfig(half_width=-1.0)
    with pytest.raises(ValueError, match="num_obstacles"):
        tracks.TrackConfig(num_obstacles=-2)
