"""The driver's training pipeline on a tiny config: purity, learning from the expert, export round trip,
and the `jaxrace train driver` / `jaxrace race` / `jaxrace calibrate --driver` faces."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace import cli, evaluate, train
from jaxrace.driver_cli import driver_preset
from jaxrace.race_cli import load_driver, parse_seeds

TINY = driver_preset("tiny")


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="num_envs"):
        dataclasses.replace(TINY, num_envs=0)
    with pytest.raises(ValueError, match="minibatches"):
        dataclasses.replace(TINY, num_envs=9)


def test_train_is_pure_and_learns_to_move():
    config = dataclasses.replace(TINY, imitation_updates=40, num_updates=2, updates_per_chunk=2, imitation_lr=1e-3)
    run = jax.jit(train.make_train(config))
    runner, metrics = run(jax.random.PRNGKey(0))
    again, _ = run(jax.random.PRNGKey(0))
    same = jax.tree_util.tree_map(lambda a, b: bool(jnp.all(a == b)), runner.train_state.params,
                                  again.train_state.params)
    assert all(jax.tree_util.tree_leaves(same))  # same key, same bits
    imitation = jax.tree_util.tree_map(np.asarray, metrics["imitation"])
    assert all(np.all(np.isfinite(v)) for k, v in imitation.items() if k != "lap_time")
    # the imitation error falls: the pixel policy learns the expert's actions
    assert imitation["imitation_error"][-1].mean() < 0.7 * imitation["imitation_error"][0].mean()
    assert runner.obs.frame.dtype == jnp.uint8

    # and the greedy pixel policy drives further than the untrained one, on a track it never saw
    trainer = train.make_trainer(config)
    env = trainer.env
    track = evaluate.held_out_track(1000, config.track)

    def distance(actor_params):
        return evaluate.race_driver(env, trainer.actor, actor_params, trainer.base_params, track, laps=1,
                                    action_repeat=config.action_repeat, max_decisions=100).distance

    untrained = trainer.init(jax.random.PRNGKey(0)).train_state.params["actor"]
    before, after = (float(jax.jit(distance)(p)) for p in (untrained, runner.train_state.params["actor"]))
    assert after > before + 15.0, (before, after)  # measured: 0.5 m untrained, 28 m after 40 updates


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("driver")
    argv = ["train", "driver", "--preset", "tiny", "--out", str(out), "--eval-seeds", "1000",
            "--validation-seeds", "2000", "--json"]
    assert cli.main(argv) == 0
    return out


def test_train_driver_writes_every_artefact(tiny_run):
    for name in ("driver.npz", "driver.json", "driver_imitation.npz", "driver_ppo.npz", "checkpoint.npz",
                 "metrics.jsonl", "curve.png", "race.json", "train.json"):
        assert (tiny_run / name).is_file(), name
    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    assert [r["phase"] for r in rows] == ["imitation"] * 2 + ["ppo"] * 2
    assert rows[-1]["decisions"] == 8 * TINY.num_envs * TINY.num_steps
    report = json.loads((tiny_run / "train.json").read_text())
    assert report["decisions_per_s"] > 0 and report["action_repeat"] == TINY.action_repeat
    chosen = report["selection"]["chosen"]
    assert chosen in ("driver_imitation", "driver_ppo")
    assert (tiny_run / "driver.npz").read_bytes() == (tiny_run / f"{chosen}.npz").read_bytes()


def test_export_load_gives_identical_actions(tiny_run):
    """The last checkpoint (actor + critic, written from the in-memory state) and the exported PPO driver,
    loaded through `load_driver`, give bit-identical actions."""
    from jaxrace import export

    actor, params, meta = load_driver(tiny_run / "driver_ppo")
    assert meta["network"]["hidden"] == TINY.hidden
    checkpoint, _ = export.load_params(tiny_run / "checkpoint")
    frames = jax.random.randint(jax.random.PRNGKey(3), (5, 2, 64, 64, 3), 0, 256).astype(jnp.uint8)
    carry = train.ResetLSTM.initial_carry(2, TINY.hidden)
    resets = jnp.zeros((5, 2), bool)
    _, mean, log_std = actor.apply(jax.tree_util.tree_map(jnp.asarray, params), carry, frames, resets)
    _, mean_ckpt, log_std_ckpt = actor.apply(jax.tree_util.tree_map(jnp.asarray, checkpoint["actor"]), carry,
                                             frames, resets)
    np.testing.assert_array_equal(np.asarray(mean), np.asarray(mean_ckpt))
    np.testing.assert_array_equal(np.asarray(log_std), np.asarray(log_std_ckpt))
    assert float(jnp.abs(mean).max()) > 0  # a real network output, not all zeros


def test_race_reports_the_fields(tiny_run, capsys):
    assert cli.main(["race", "--driver", str(tiny_run / "driver.npz"), "--seeds", "1000-1001", "--laps", "1",
                     "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"completion_rate", "mean_lap_time_s", "limit_lap_time_s", "lap_time_ratio"} <= set(report)
    assert 0.0 <= report["completion_rate"] <= 1.0 and report["tracks"] == 2
    assert report["limit_lap_time_s"] > 10.0


def test_race_rejects_bad_input(tmp_path, capsys):
    assert cli.main(["race", "--driver", str(tmp_path / "none.npz")]) == 2
    for bad in ("5-3", "x", "-2"):
        with pytest.raises(cli.UsageError):
            parse_seeds(bad)
    assert parse_seeds("1,4-6") == [1, 4, 5, 6]


def test_summary_counts_laps_and_flying_lap_means():
    """evaluate.summarise on hand-made reports: completion and flying-lap means."""
    report = evaluate.RaceReport(
        laps_done=jnp.array([3, 1]), distance=jnp.array([2400.0, 900.0]),
        lap_times=jnp.array([[40.0, 30.0, 32.0], [41.0, 0.0, 0.0]]),
        race_time=jnp.array([102.0, 60.0]), crashed=jnp.array([False, True]), finished=jnp.array([True, False]),
        limit_lap_time=jnp.array([25.0, 20.0]), centreline_limit_lap_time=jnp.array([27.0, 22.0]))
    s = evaluate.summarise(report, 3)
    assert s["completion_rate"] == pytest.approx(4 / 6)
    assert s["mean_lap_time_s"] == pytest.approx((30 + 32 + 41) / 3)  # flying laps, or the only lap
    assert s["lap_time_ratio"] == pytest.approx((31 / 25 + 41 / 20) / 2)
    assert s["crashes"] == 1 and s["races_finished"] == 1


def test_kill_9_then_resume_ends_with_the_same_bytes(tiny_run, tmp_path, capsys):
    """A run SIGKILLed after 3 of its 4 chunks, then resumed, ends with byte-identical exports to the
    uninterrupted run (so the same seed and config also give the same bytes in another process)."""
    import os
    import subprocess
    import sys

    from jaxrace.driver_cli import KILL_AFTER_CHUNKS

    args = ["train", "driver", "--preset", "tiny", "--eval-seeds", "", "--validation-seeds", "2000", "--json",
            "--out", str(tmp_path / "killed")]
    out = tmp_path / "killed"
    proc = subprocess.run([sys.executable, "-m", "jaxrace", *args], env={**os.environ, KILL_AFTER_CHUNKS: "3"},
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == -9, proc.stderr[-2000:]
    assert (out / "resume.npz").is_file() and not (out / "driver_ppo.npz").exists()
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 3
    capsys.readouterr()
    assert cli.main(args + ["--resume", "--seed", "1"]) == 2  # another run's state is refused
    assert "another run" in capsys.readouterr().err
    assert cli.main(args + ["--resume"]) == 0
    for name in ("driver_ppo.npz", "driver_imitation.npz", "driver.npz"):
        assert (out / name).read_bytes() == (tiny_run / name).read_bytes(), name
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [2, 4, 6, 8]
    assert cli.main(["train", "driver", "--preset", "tiny", "--out", str(tmp_path / "none"), "--resume"]) == 2


def test_env_batch_sharded_over_two_devices_matches_one(tiny_run, tmp_path):
    """The driver's env batch split over 2 forced CPU host devices (gradients all-reduced by XLA) trains to the
    same parameters as 1 device: bit for bit on this config (the test allows float tolerance)."""
    import os
    import subprocess
    import sys

    from jaxrace import export

    out = tmp_path / "two"
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    proc = subprocess.run([sys.executable, "-m", "jaxrace", "train", "driver", "--preset", "tiny", "--devices", "2",
                           "--eval-seeds", "", "--validation-seeds", "2000", "--json", "--out", str(out)],
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((out / "train.json").read_text())["devices"] == 2
    one, _ = export.load_params(tiny_run / "driver_ppo")
    two, _ = export.load_params(out / "driver_ppo")
    flat_one, flat_two = export.flatten_params(one), export.flatten_params(two)
    for name in flat_one:
        np.testing.assert_allclose(flat_two[name], flat_one[name], rtol=1e-4, atol=1e-5, err_msg=name)


def test_ctrl_c_saves_and_exits_cleanly(tmp_path):
    """SIGINT mid-training: exit code 130, a one-line hint (no traceback), and a resume.npz to continue from."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "interrupted"
    proc = subprocess.Popen([sys.executable, "-m", "jaxrace", "train", "driver", "--preset", "tiny",
                             "--imitation-updates", "2000", "--eval-seeds", "", "--validation-seeds", "2000",
                             "--json", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not (out / "resume.npz").is_file() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert proc.poll() is None, "finished before it could be interrupted"
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted" in err and "--resume" in err and "Traceback" not in err
    from jaxrace import checkpoint

    with np.load(out / "resume.npz") as archive:
        assert "header" in archive.files and len(archive.files) > 10
    assert checkpoint.FORMAT == "jaxrace-state/1"
