"""The Gymnasium adapter: registered id, spaces, deterministic resets, and Gymnasium's own checker."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import jaxrace.errors  # noqa: E402
import jaxrace.gym  # noqa: E402,F401  (registers JaxRace-v0)

SMALL = dict(texture_size=512)  # a coarser map keeps the per-reset rasterisation cheap in tests


def test_passes_gymnasium_env_checker():
    env = gymnasium.make("JaxRace-v0", render_mode="rgb_array", **SMALL)
    check_env(env.unwrapped)
    env.close()


def test_spaces_reset_and_info():
    env = gymnasium.make("JaxRace-v0", render_mode="rgb_array", **SMALL)
    assert env.observation_space == gymnasium.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    assert env.action_space.shape == (4,)
    obs, info = env.reset(seed=3)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, again)
    other, _ = env.reset(seed=4)
    assert not np.array_equal(obs, other)  # another seed, another track
    obs, reward, terminated, truncated, info = env.step(np.array([0.0, 1.0, 0.0, 0.0], np.float32))
    for key in ("lap", "lap_time", "race_time", "fuel", "tire", "pit_stops"):
        assert key in info
    assert info["race_time"] == pytest.approx(0.08)  # one decision: 4 physics steps of 0.02 s
    assert 0.0 <= info["fuel"] <= 1.0 and 0.0 <= info["tire"] <= 1.0
    assert isinstance(reward, float) and not terminated and not truncated
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    env.close()


def test_a_pretrained_drivers_settings_make_its_env():
    from jaxrace import policies

    policy = policies.load("racing")
    env = gymnasium.make("JaxRace-v0", **policy.env_overrides, pool_size=2)
    config = env.unwrapped._env.config
    assert (config.view_metres, config.steer_grip, config.car_row) == (110.0, 1.5, 0.92)
    assert env.unwrapped._env.action_repeat == 4
    with pytest.raises(jaxrace.errors.ConfigError, match="view_metre"):
        gymnasium.make("JaxRace-v0", view_metre=3.0)
