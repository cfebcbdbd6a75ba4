"""jaxrace.policies: the shipped racing driver, loaded by name, races the functional env (`Race-v0`) and the
Gymnasium env (`JaxRace-v0`) as `jaxrace race --driver` races it: the same laps, lap times within 1 %."""

import json

import jax
import numpy as np
import pytest

import jaxrace
from jaxrace import cli, policies
from jaxrace.errors import ExportError
from jaxrace.race.evaluate import held_out_tracks
from jaxrace.sim.track import TrackConfig

SEEDS, LAPS = [1000, 1001], 2


@pytest.fixture(scope="module")
def racing():
    return policies.load("racing")


def race_functional(policy, track, decisions=800):
    """The driver on Race-v0 over one held-out track, greedy, `LAPS` laps: completed lap times."""
    env, params = jaxrace.make(policy.env_id, **policy.env_overrides, num_laps=LAPS, tracks=track)

    def decide(carry, key):
        obs, state, memory, over = carry
        memory, action = policy.act(memory, obs[None])
        obs, state, _, terminated, info = env.step_env(key, state, action[0], params)
        lap_time = jax.numpy.where(info["lap_completed"] & ~over, info["lap_time"], 0.0)
        return (obs, state, memory, over | terminated), lap_time

    obs, state = env.reset(jax.random.PRNGKey(0), params)
    _, lap_times = jax.jit(lambda c: jax.lax.scan(decide, c, jax.random.split(jax.random.PRNGKey(1), decisions)))(
        (obs, state, policy.init_carry(1), False))
    lap_times = np.asarray(lap_times)
    return lap_times[lap_times > 0]


def race_gymnasium(policy, track):
    gymnasium = pytest.importorskip("gymnasium")
    import jaxrace.gym  # noqa: F401  (registers JaxRace-v0)

    env = gymnasium.make("JaxRace-v0", **policy.env_overrides, num_laps=LAPS, tracks=track)
    act = jax.jit(policy.act)
    obs, info = env.reset(seed=0)
    memory, lap_times, laps = policy.init_carry(1), [], 0
    for _ in range(800):
        memory, action = act(memory, obs[None])
        obs, _, terminated, truncated, info = env.step(np.asarray(action[0]))
        if info["lap"] > laps:
            laps = info["lap"]
            lap_times.append(info["lap_time"])
        if terminated or truncated:
            break
    return np.array(lap_times)


def test_the_shipped_driver_laps_every_face_as_the_race_runner(racing, capsys):
    assert cli.main(["race", "--driver", str(policies.pretrained_dir() / "racing" / "driver.npz"),
                     "--seeds", f"{SEEDS[0]}-{SEEDS[-1]}", "--laps", str(LAPS), "--json"]) == 0
    runner = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["per_track"]
    tracks = held_out_tracks(SEEDS, racing.env_overrides.get("track", TrackConfig()))
    for i, seed in enumerate(SEEDS):
        track = jax.tree_util.tree_map(lambda x, i=i: x[i], tracks)
        expected = np.array(runner["lap_times_s"][i])
        assert runner["laps_done"][i] == LAPS
        for face, lap_times in (("Race-v0", race_functional(racing, track)), ("JaxRace-v0",
                                                                              race_gymnasium(racing, track))):
            print(f"track {seed} {face}: {np.round(lap_times, 3)} s; jaxrace race: {np.round(expected, 3)} s")
            assert lap_times.shape == expected.shape, face
            np.testing.assert_allclose(lap_times, expected, rtol=0.01, err_msg=face)


def test_load_by_name_and_by_path_and_the_errors(racing, tmp_path):
    assert set(policies.available()) >= {"racing", "long", "stints", "stints/pit", "racing/pit"}
    by_path = policies.load(policies.pretrained_dir() / "racing" / "driver.npz")
    assert by_path.env_overrides == racing.env_overrides and racing.kind == "driver"
    assert racing.env_overrides["action_repeat"] == 4 and racing.env_id == "Race-v0"
    pit = policies.load("stints/pit")
    env, params = jaxrace.make(pit.env_id, **pit.env_overrides)
    obs, _ = env.reset(jax.random.PRNGKey(0), params)
    _, action = jax.jit(pit.act)(pit.init_carry(2), np.stack([obs, obs]))
    assert action.shape == (2,) and bool(env.action_space(params).contains(action[0]))
    with pytest.raises(ExportError, match="racing"):
        policies.load("no-such-policy")
    (tmp_path / "bad.npz").write_bytes(b"not an archive")
    (tmp_path / "bad.json").write_text(json.dumps({"layer": "table"}))
    with pytest.raises(ExportError, match="metadata"):
        policies.load(tmp_path / "bad.npz")
