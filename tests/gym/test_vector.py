"""The batched Gymnasium env and its SB3 face: registration, spaces, equality with N single `JaxRace-v0` envs
(gymnasium's own SyncVectorEnv over them, same-step autoreset), seeding, bad input, one device call and one host
transfer per step, and a short SB3 PPO run."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from gymnasium.utils.passive_env_checker import check_obs  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402
from gymnasium.vector.utils import batch_space  # noqa: E402

import jaxrace.gym  # noqa: E402  (registers JaxRace-v0 and its vector entry point)
from jaxrace.errors import ConfigError  # noqa: E402
from jaxrace.gym_vector import JaxRaceVectorEnv  # noqa: E402

N = 3  # one batch size everywhere, so every test reuses the same compiled step
SMALL = dict(texture_size=512, action_repeat=1)  # a coarser map: a cheaper pool; one physics step a step
DT = 0.02
# env 0 steers off and crashes, env 1 brakes and times out, env 2 drifts off later: episodes end out of step
ACTIONS = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [-0.3, 0.6, 0.0, 0.0]], np.float32)


def make_vec(**options):
    return gymnasium.make_vec("JaxRace-v0", num_envs=N, vectorization_mode="vector_entry_point", **SMALL, **options)


def assert_same_batch(ours, theirs):
    """Equal up to float rounding: vmapped arithmetic rounds a little differently from the unbatched single env,
    and a sliding car amplifies that to ~1e-4 relative in its speed; counts, flags and events must be exact."""
    obs, reward, terminated, truncated, info = ours
    assert np.mean(obs != theirs[0]) < 5e-3
    np.testing.assert_allclose(reward, theirs[1], rtol=1e-3, atol=1e-4)
    np.testing.assert_array_equal(terminated, theirs[2])
    np.testing.assert_array_equal(truncated, theirs[3])
    assert_same_info(info, theirs[4])


def assert_same_info(info, reference):
    assert sorted(info) == sorted(reference)
    for key, value in reference.items():
        if key == "final_obs":
            mask = reference["_final_obs"]
            assert [o is None for o in info[key]] == [o is None for o in value]
            for a, b in zip(info[key][mask], value[mask]):
                assert np.mean(a != b) < 5e-3
        elif isinstance(value, dict):
            assert_same_info(info[key], value)
        elif key.startswith("_"):
            np.testing.assert_array_equal(info[key], value)
        elif np.issubdtype(value.dtype, np.floating):
            mask = reference[f"_{key}"]
            np.testing.assert_allclose(info[key][mask], value[mask], rtol=1e-2, atol=1e-3, err_msg=key)
        else:
            mask = reference[f"_{key}"]
            np.testing.assert_array_equal(info[key][mask], value[mask], err_msg=key)


def test_make_vec_gives_the_batched_env_with_the_single_env_spaces():
    envs = make_vec()
    assert isinstance(envs.unwrapped, JaxRaceVectorEnv) and envs.num_envs == N
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    single = gymnasium.make("JaxRace-v0", **SMALL)
    assert envs.single_observation_space == single.observation_space == gymnasium.spaces.Box(0, 255, (64, 64, 3),
                                                                                              np.uint8)
    assert envs.single_action_space == single.action_space
    assert envs.observation_space == batch_space(single.observation_space, N)
    assert envs.action_space == batch_space(single.action_space, N) and envs.action_space.shape == (N, 4)
    envs.close()


def test_passes_gymnasium_vector_checks_and_wrappers():
    """Gymnasium 1.4 ships no vector env checker: its passive obs check per env, the batched spaces, the info
    layout, and its vector RecordEpisodeStatistics, which must read this env's SAME_STEP episodes right."""
    envs = gymnasium.wrappers.vector.RecordEpisodeStatistics(make_vec(max_steps=4))
    obs, info = envs.reset(seed=0)
    envs.action_space.seed(0)
    for _ in range(5):
        assert obs in envs.observation_space and obs.dtype == np.uint8
        for single in obs:
            check_obs(single, envs.single_observation_space, "step")
        for key in ("lap", "lap_time", "race_time", "fuel", "tire", "pit_stops", "speed", "off_track", "box_pending"):
            assert info[key].shape == (N,) and info[f"_{key}"].all()
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
        assert reward.shape == terminated.shape == truncated.shape == (N,)
        assert reward.dtype == np.float32 and terminated.dtype == truncated.dtype == np.bool_
        assert not (terminated & truncated).any()
    assert list(envs.length_queue) == [4] * N  # the 4-step limit ended every first episode, counted right
    envs.close()


def test_trajectories_equal_single_envs_across_episode_ends():
    """SyncVectorEnv(SAME_STEP) over N single JaxRace-v0 envs seeded s + i is the reference, through crashes
    and a time limit at different steps (the autoreset of only some envs)."""
    ours = make_vec(max_steps=120)
    reference = gymnasium.make_vec("JaxRace-v0", num_envs=N, vectorization_mode="sync", max_steps=120,
                                   vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **SMALL)
    first, first_info = ours.reset(seed=1)
    ref_first, ref_info = reference.reset(seed=1)
    assert np.array_equal(first, ref_first)
    assert_same_info(first_info, ref_info)
    partial_ends = terminations = 0
    for _ in range(125):
        step = ours.step(ACTIONS)
        assert_same_batch(step, reference.step(ACTIONS))
        done = step[2] | step[3]
        partial_ends += bool(done.any() and not done.all())
        terminations += int(step[2].sum())
    assert partial_ends >= 2 and terminations >= 2  # env 0 and 2 crashed at their own steps, env 1 timed out
    ours.close()
    reference.close()


def test_same_step_autoreset_returns_the_next_episode_and_keeps_the_last():
    envs = make_vec(max_steps=5)
    envs.reset(seed=10)
    singles = [jaxrace.gym.JaxRaceEnv(max_steps=5, **SMALL) for _ in range(N)]
    for i, single in enumerate(singles):
        single.reset(seed=10 + i)
    for _ in range(5):
        obs, reward, terminated, truncated, info = envs.step(ACTIONS)
        last = [single.step(ACTIONS[i]) for i, single in enumerate(singles)]
    assert truncated.all() and not terminated.any()
    assert info["_final_obs"].all() and info["_final_info"].all()
    for i, single in enumerate(singles):
        np.testing.assert_array_equal(info["final_obs"][i], last[i][0])  # the ended episode's last frame
        assert info["final_info"]["race_time"][i] == pytest.approx(5 * DT)
        fresh, fresh_info = single.reset()  # what the single env starts next: its stream's next track
        np.testing.assert_array_equal(obs[i], fresh)
        assert info["race_time"][i] == fresh_info["race_time"] == 0.0
    obs, _, terminated, truncated, info = envs.step(ACTIONS)  # the new episodes run on
    assert not (terminated | truncated).any() and "final_obs" not in info
    np.testing.assert_allclose(info["race_time"], DT)
    envs.close()


def test_reset_seed_gives_the_same_batch():
    envs = make_vec()
    obs, info = envs.reset(seed=7)
    after = envs.step(ACTIONS)
    again, again_info = envs.reset(seed=7)
    np.testing.assert_array_equal(obs, again)
    assert_same_info(again_info, info)
    np.testing.assert_array_equal(envs.step(ACTIONS)[0], after[0])
    listed, _ = envs.reset(seed=[7, 8, 9])  # env i of seed s is seeded s + i
    np.testing.assert_array_equal(listed, obs)
    other, _ = envs.reset(seed=8)
    np.testing.assert_array_equal(other[:2], obs[1:])
    assert not np.array_equal(other[2], obs[2])
    assert not np.array_equal(obs[1], obs[2])  # each env draws its own track from the pool (here two differ)
    with pytest.raises(ConfigError, match="3 ints"):
        envs.reset(seed=[1, 2])
    envs.close()


@pytest.mark.parametrize("bad", [np.zeros((N, 3), np.float32), np.zeros(4, np.float32), np.zeros((N + 1, 4)),
                                 np.full((N, 4), "a"), "steer", [[0.0] * 4] * (N - 1)])
def test_bad_actions_name_the_expected_shape(bad):
    envs = JaxRaceVectorEnv(N, **SMALL)
    with pytest.raises(ConfigError, match="before"):
        envs.step(np.zeros((N, 4), np.float32))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(3, 4\)"):  # a ConfigError is a ValueError too
        envs.step(bad)
    envs.close()


def test_nan_actions_count_as_zero_as_in_the_single_env():
    nan = ACTIONS.copy()
    nan[:, 0] = np.nan
    nan[1, 1] = np.inf
    zeroed = np.where(np.isfinite(nan), nan, 0.0).astype(np.float32)
    envs = make_vec()
    single = jaxrace.gym.JaxRaceEnv(**SMALL)
    results = []
    for actions in (nan, zeroed):
        envs.reset(seed=4)
        single.reset(seed=4)
        results.append((envs.step(actions), single.step(actions[0])))
    (vec_nan, single_nan), (vec_zero, _) = results
    assert_same_batch(vec_nan, vec_zero)
    assert np.isfinite(vec_nan[1]).all() and np.isfinite(vec_nan[4]["speed"]).all()
    np.testing.assert_array_equal(vec_nan[0][0], single_nan[0])
    assert vec_nan[1][0] == pytest.approx(single_nan[1], abs=1e-5)
    envs.close()


def test_one_device_call_and_one_host_transfer_per_step(monkeypatch):
    """The jitted step runs once per batch and its outputs come back in one device_get of the whole tuple: no
    jax array is read on the host outside it (an implicit transfer goes through ArrayImpl._value)."""
    envs = JaxRaceVectorEnv(N, max_steps=2, **SMALL)
    envs.reset(seed=0)
    calls, gets, stray, inside = [], [], [], [False]
    step_fn, device_get = envs._step_fn, jax.device_get
    array_type = type(jnp.zeros(1))
    value = array_type.__dict__["_value"]

    def counting_get(tree):
        gets.append(len(jax.tree_util.tree_leaves(tree)))
        inside[0] = True
        try:
            return device_get(tree)
        finally:
            inside[0] = False

    def watched_value(self):
        if not inside[0]:
            stray.append(self.shape)
        return value.fget(self)

    monkeypatch.setattr(envs, "_step_fn", lambda *args: calls.append(1) or step_fn(*args))
    monkeypatch.setattr(jax, "device_get", counting_get)
    monkeypatch.setattr(array_type, "_value", property(watched_value))
    for step in (1, 2):  # the second step ends the episodes and resets them on the device
        _, _, _, truncated, info = envs.step(ACTIONS)
        assert len(calls) == len(gets) == step and stray == []
    assert truncated.all() and info["_final_obs"].all()
    assert gets[0] == 5 + 2 * len(jaxrace.gym.INFO_KEYS)  # frames, reward, flags, info, final frames and info
    assert all(isinstance(leaf, jax.Array) for leaf in jax.tree_util.tree_leaves(envs._carry))
    envs.close()


def test_render_returns_one_view_per_env():
    envs = JaxRaceVectorEnv(N, render_mode="rgb_array", **SMALL)
    assert envs.render() is None
    envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == N and frames[0].shape == (256, 256, 3) and frames[0].dtype == np.uint8
    envs.close()


def test_sb3_vec_env_trains_ppo():
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor

    from jaxrace.gym_vector import JaxRaceSB3VecEnv

    torch.set_num_threads(1)
    env = JaxRaceSB3VecEnv(num_envs=N, max_steps=3, **SMALL)
    assert env.seed(5) == [5, 6, 7]
    obs = env.reset()
    np.testing.assert_array_equal(obs, make_vec().reset(seed=5)[0])
    assert env.get_attr("render_mode") == [None] * N and env.env_is_wrapped(Monitor) == [False] * N
    assert env.env_method("render", indices=[0]) == [None]
    calls, step_fn = [], env.venv._step_fn
    env.venv._step_fn = lambda *args: calls.append(1) or step_fn(*args)
    for _ in range(3):
        obs, reward, done, infos = env.step(ACTIONS)
    assert len(calls) == 3 and done.all() and reward.dtype == np.float32 and obs.shape == (N, 64, 64, 3)
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert infos[0]["terminal_observation"].shape == (64, 64, 3) and infos[0]["race_time"] == pytest.approx(3 * DT)
    assert env.reset_infos[0]["race_time"] == 0.0
    env.venv._step_fn = step_fn

    env = VecCheckNan(VecMonitor(JaxRaceSB3VecEnv(num_envs=N, max_steps=40, **SMALL)), raise_exception=True)
    model = PPO("CnnPolicy", env, n_steps=32, batch_size=48, n_epochs=1, device="cpu", seed=0, verbose=0)
    model.learn(total_timesteps=3 * N * 32)
    assert model.num_timesteps == 3 * N * 32 and len(model.ep_info_buffer) >= N
    env.close()
