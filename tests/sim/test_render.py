"""The rasteriser: shapes, determinism, where things are drawn, HUD bars, other cars, jit(vmap)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.sim import render
from jaxrace.sim.env import EnvConfig, RaceEnv
from jaxrace.sim.expert import expert_action, speed_profile

TEX = 512  # a coarser map than the default keeps the tests quick; the code path is the same


def colour(material):
    return render.PALETTE[material]


def count(frame, material):
    return int(np.sum(np.all(np.asarray(frame) == colour(material), axis=-1)))


@pytest.fixture(scope="module")
def two_cars():
    env = RaceEnv(EnvConfig(num_cars=2, frame_size=64, texture_size=TEX))
    params = env.default_params()
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    return env, params, obs, state


@pytest.fixture(scope="module")
def one_car():
    env = RaceEnv(EnvConfig(num_cars=1, frame_size=64, texture_size=TEX))
    params = env.default_params()
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(1), params)
    return env, params, obs, state, jax.jit(env.render)


def test_frame_shape_dtype_and_size_is_configurable(two_cars):
    _, _, obs, _ = two_cars
    assert obs.frame.shape == (2, 64, 64, 3) and obs.frame.dtype == jnp.uint8
    assert obs.features.shape[0] == 2  # the features stay beside the frame
    key = jax.random.PRNGKey(0)
    env = RaceEnv(EnvConfig(frame_size=96, texture_size=TEX))
    obs, _ = jax.eval_shape(env.reset, key, env.default_params())
    assert obs.frame.shape == (1, 96, 96, 3) and obs.frame.dtype == jnp.uint8
    obs, state = jax.eval_shape(RaceEnv().reset, key, RaceEnv().default_params())
    assert obs.frame is None and state.texture is None  # frame_size=0 (the default): features only


def test_invalid_render_config_raises():
    with pytest.raises(ValueError, match="texture_size"):
        EnvConfig(frame_size=64, texture_size=1000)
    with pytest.raises(ValueError, match="frame_size"):
        EnvConfig(frame_size=-1)


def test_a_lower_car_sees_further_ahead_at_the_same_zoom():
    # the car's row moves, the metres per pixel do not: the view ahead grows by the rows it gained
    base, low = (render.RenderConfig(64, 110.0, True, TEX, row) for row in (render.CAR_ROW_FRACTION, 0.92))
    (base_ahead, _), (low_ahead, _) = render._camera_axes(base), render._camera_axes(low)
    assert low.metres_per_pixel == base.metres_per_pixel
    np.testing.assert_allclose(low_ahead.max() - base_ahead.max(),
                               (0.92 - render.CAR_ROW_FRACTION) * base.view_rows * base.metres_per_pixel, rtol=1e-5)
    assert render.own_car_pixels(low)[:, 0].min() > render.own_car_pixels(base)[:, 0].max()
    env = RaceEnv(EnvConfig(frame_size=64, view_metres=110.0, texture_size=TEX, car_row=0.92))
    obs, _ = jax.jit(env.reset)(jax.random.PRNGKey(1), env.default_params())
    rows, cols = render.own_car_pixels(env.config.render_config).T
    on_car = np.asarray(obs.frame)[0, rows, cols]  # (P, 3): body or nose colour, drawn where the car is
    assert np.all((on_car == colour(render.OWN_CAR)).all(-1) | (on_car == colour(render.OWN_NOSE)).all(-1))
    with pytest.raises(ValueError, match="car_row"):
        EnvConfig(frame_size=64, car_row=1.0)


def test_frames_are_deterministic(one_car):
    env, params, obs, _, _ = one_car
    obs2, _ = jax.jit(env.reset)(jax.random.PRNGKey(1), params)
    np.testing.assert_array_equal(np.asarray(obs.frame), np.asarray(obs2.frame))


def test_own_car_is_at_the_same_place_in_every_frame_and_the_view_moves(one_car):
    env, params, _, state, _ = one_car
    profile = speed_profile(state.track, params)

    def body(state, key):
        obs, state, *_ = env.step(key, state, expert_action(state, params, profile), params)
        return state, obs.frame[0]

    _, frames = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(2), 150)))(state)
    frames = np.asarray(frames[::30])
    rows, cols = render.own_car_pixels(env.config.render_config).T
    car_colours = np.stack([colour(render.OWN_CAR), colour(render.OWN_NOSE)])
    on_car = frames[:, rows, cols]  # (T, P, 3)
    assert np.all(np.any(np.all(on_car[:, :, None] == car_colours[None, None], axis=-1), axis=-1))
    # The world moves under the car (grass texture and road), so consecutive frames differ.
    assert all(not np.array_equal(a, b) for a, b in zip(frames[:-1], frames[1:]))


def test_a_car_on_grass_sees_mostly_grass(one_car):
    env, params, _, state, render_fn = one_car
    far = jnp.max(state.track.xy[:, 0]) + 80.0  # well outside the track's bounding box
    state = state.replace(car=state.car.replace(x=jnp.full((1,), far)))
    frame = np.asarray(render_fn(state, params)[0])
    view = frame[: env.config.render_config.view_rows]
    grass = sum(count(view, g) for g in render.GRASS_IDS)
    assert grass / (view.shape[0] * view.shape[1]) > 0.9
    assert count(view, render.ROAD) == 0
    # ... and the grass has a texture: several shades are visible.
    assert sum(count(view, g) > 20 for g in render.GRASS_IDS) >= 2


def test_a_car_on_the_road_sees_road_and_the_start_line(one_car):
    env, params, obs, _, _ = one_car
    frame = np.asarray(obs.frame[0])
    assert count(frame, render.ROAD) + count(frame, render.PIT_ROAD) > 200
    assert count(frame, render.LINE_WHITE) > 0 and count(frame, render.LINE_BLACK) > 0


def hud_count(env, params, state, render_fn, field):
    frame = np.asarray(render_fn(state, params)[0])
    hud = frame[env.config.render_config.view_rows :]
    return count(hud, render.HUD_FILL[render.HUD_FIELDS.index(field)])


def test_hud_tyre_bar_shows_the_compound(one_car):
    env, params, _, state, render_fn = one_car
    tire_bar = lambda s: np.asarray(render_fn(s, params)[0])[env.config.render_config.view_rows:]
    medium = tire_bar(state)  # the default set: the tire colour every earlier driver saw
    assert count(medium, render.HUD_FILL[render.HUD_FIELDS.index("tire")]) > 0
    for compound, fill in ((0, render.TIRE_SOFT), (2, render.TIRE_HARD)):
        fitted = tire_bar(state.replace(res=state.res.replace(compound=jnp.full((1,), compound, jnp.int32))))
        assert count(fitted, fill) == count(medium, render.HUD_FILL[render.HUD_FIELDS.index("tire")]) > 0
        assert count(medium, fill) == 0


def test_hud_bars_follow_fuel_tire_speed_and_flags(one_car):
    env, params, _, state, render_fn = one_car
    res, race, car = state.res, state.race, state.car
    full = hud_count(env, params, state, render_fn, "fuel")
    low = hud_count(env, params, state.replace(res=res.replace(fuel=jnp.full((1,), 0.3))), render_fn, "fuel")
    assert full > 0 and low < 0.5 * full
    worn = hud_count(env, params, state.replace(res=res.replace(tire=jnp.full((1,), 0.2))), render_fn, "tire")
    assert worn < 0.5 * hud_count(env, params, state, render_fn, "tire")
    fast = state.replace(car=car.replace(speed=jnp.full((1,), 40.0)))
    assert hud_count(env, params, fast, render_fn, "speed") > hud_count(env, params, state, render_fn, "speed")
    boxed = state.replace(race=race.replace(box_pending=jnp.ones((1,), bool)))
    assert hud_count(env, params, state, render_fn, "box") == 0 < hud_count(env, params, boxed, render_fn, "box")
    backwards = state.replace(race=race.replace(heading_error=jnp.full((1,), 3.0)))
    assert hud_count(env, params, state, render_fn, "backwards") == 0
    assert hud_count(env, params, backwards, render_fn, "backwards") > 0
    # Steering fills from the middle of its bar towards the side it steers to.
    left = state.replace(car=car.replace(steer=jnp.full((1,), 0.4)))
    right = state.replace(car=car.replace(steer=jnp.full((1,), -0.4)))
    steer_colour = colour(render.HUD_FILL[render.HUD_FIELDS.index("steer")])

    def steer_columns(s):
        hud_row = np.asarray(render_fn(s, params)[0])[-2]  # an inner row of the HUD strip
        return np.nonzero(np.all(hud_row == steer_colour, axis=-1))[0]

    to_left, to_right = steer_columns(left), steer_columns(right)
    assert len(to_left) > 1 and len(to_right) > 1 and to_left.mean() < to_right.mean()


def test_other_cars_appear_when_near_and_not_when_far(two_cars):
    env, params, _, state = two_cars
    car = state.car
    ahead = jnp.stack([car.x[0] + 10 * jnp.cos(car.yaw[0]), car.y[0] + 10 * jnp.sin(car.yaw[0])])
    near = state.replace(car=car.replace(x=car.x.at[1].set(ahead[0]), y=car.y.at[1].set(ahead[1])))
    far = state.replace(car=car.replace(x=car.x.at[1].add(300.0)))
    render_fn = jax.jit(env.render)
    frames_near, frames_far = np.asarray(render_fn(near, params)), np.asarray(render_fn(far, params))
    assert count(frames_near[0], render.OTHER_CAR) > 4  # car 0 sees car 1 ...
    assert count(frames_far[0], render.OTHER_CAR) == 0
    # ... drawn above its own car (the view points along the heading) and distinct from it.
    rows = np.nonzero(np.all(frames_near[0] == colour(render.OTHER_CAR), axis=-1))[0]
    own_rows = render.own_car_pixels(env.config.render_config)[:, 0]
    assert rows.mean() < own_rows.min()
    assert count(frames_near[0], render.OWN_CAR) == count(frames_far[0], render.OWN_CAR) > 0


def test_render_under_jit_vmap_matches_single_envs_and_the_pool_path():
    env = RaceEnv(EnvConfig(num_cars=3, frame_size=64, texture_size=TEX))
    params = env.with_track_pool(env.default_params(), jax.random.PRNGKey(5), 2)
    keys = jax.random.split(jax.random.PRNGKey(6), 3)
    obs, states = jax.jit(jax.vmap(env.reset, (0, None)))(keys, params)
    assert obs.frame.shape == (3, 3, 64, 64, 3)
    assert states.texture is None  # pool maps are shared through params, never copied into the state
    render_fn = jax.jit(env.render)
    for i in range(3):
        state = jax.tree_util.tree_map(lambda x, i=i: x[i], states)
        np.testing.assert_array_equal(np.asarray(render_fn(state, params)), np.asarray(obs.frame[i]))
    # The same track rasterised on its own (no pool) gives the same frames.
    own_map = jax.jit(render.build_texture, static_argnums=(1, 2))(state.track, env.config.track,
                                                                    env.config.render_config)
    alone = render_fn(state.replace(texture=own_map), params.replace(textures=None))
    np.testing.assert_array_equal(np.asarray(alone), np.asarray(obs.frame[2]))


def test_track_map_has_its_markings():
    from jaxrace.sim.track import TrackConfig

    cfg = EnvConfig(frame_size=64, texture_size=TEX, track=TrackConfig(num_friction_zones=2, num_obstacles=3))
    env = RaceEnv(cfg)
    _, state = jax.jit(env.reset)(jax.random.PRNGKey(3), env.default_params())
    ids = np.asarray(state.texture.ids)
    for material in (render.ROAD, render.PIT_ROAD, render.PIT_BOX, render.LINE_WHITE, render.KERB_RED,
                     render.PIT_WALL_BLUE, render.ROAD_LOW_GRIP, render.OBSTACLE):
        assert np.any(ids == material), render.PALETTE[material]
    # Road area is about length x width (texels are square).
    texel = render.texel_metres(cfg.track, cfg.render_config)
    road = np.isin(ids, [render.ROAD, render.ROAD_LOW_GRIP, render.PIT_ROAD, render.PIT_BOX, render.LINE_WHITE,
                         render.LINE_BLACK, render.OBSTACLE]).sum() * texel**2
    expected = float(state.track.length) * 2 * cfg.track.half_width
    assert 0.85 * expected < road < 1.15 * expected
