"""The strategist's trainer and `jaxrace train pit`."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace import cli, export, pit_train, ppo, strategy
from jaxrace.networks import PitMLP

TINY = pit_train.PitTrainConfig(
    num_envs=32, num_steps=10, num_updates=4, hidden=(8,),
    ppo=ppo.PPOConfig(learning_rate=3e-3, gamma=1.0, num_epochs=1, num_minibatches=4),
)


def leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b),
                                                    strict=True))


def test_train_is_pure_and_vmappable_over_seeds():
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    train = jax.jit(jax.vmap(pit_train.make_train(TINY)))
    runner, metrics = train(keys)
    again, _ = train(keys)
    assert leaves_equal(runner.train_state.params, again.train_state.params)  # same key -> same bits
    assert metrics["greedy_t_total"].shape == (2, TINY.num_updates)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in metrics.values())
    first, second = (jax.tree_util.tree_map(lambda x, i=i: x[i], runner.train_state.params) for i in range(2))
    assert not leaves_equal(first, second)  # the seeds really differ


def test_presets_and_reward_modes():
    paper = pit_train.preset("paper")
    assert paper.num_envs == 1 and paper.num_steps == 2048 and paper.ppo.num_epochs == 40
    assert paper.steps_per_update // paper.ppo.num_minibatches == 64  # SB3 batch_size 64
    assert paper.ppo.learning_rate == 7e-5 and paper.ppo.ent_coef == 0.01 and paper.ppo.max_grad_norm == 0.5
    assert pit_train.preset("fast", "paper").env.reward_mode == "paper"
    with pytest.raises(ValueError):
        pit_train.preset("fastest")
    with pytest.raises(ValueError):
        strategy.StrategyConfig(reward_mode="lap_time")


# ------------------------------------------------------------------------------------------------ CLI
@pytest.mark.parametrize(
    "argv",
    [
        ["train", "pit", "--seeds", "0"],
        ["train", "pit", "--reward", "points"],
        ["train", "pit", "--preset", "slow"],
        ["train", "driver", "--preset", "huge"],
        ["train", "all", "--envs", "0"],
        ["train", "driver", "--eval-seeds", "9-2"],
        ["train", "pit", "--updates", "-3"],
    ],
)
def test_cli_rejects_bad_flags(argv, capsys, tmp_path):
    argv = [*argv, "--out", str(tmp_path / "run")]
    try:
        code = cli.main(argv)  # our own checks return 2 ...
    except SystemExit as exit_info:  # ... argparse's exit with 2
        code = exit_info.code
    assert code == 2
    assert "error" in capsys.readouterr().err


def test_cli_refuses_to_overwrite_and_non_directory_out(tmp_path, capsys):
    (tmp_path / "pit.npz").write_bytes(b"")
    assert cli.main(["train", "pit", "--out", str(tmp_path)]) == 2
    assert "--force" in capsys.readouterr().err
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    assert cli.main(["train", "pit", "--out", str(not_a_dir)]) == 2


def test_cli_trains_exports_and_reports(tmp_path, capsys):
    code = cli.main(["train", "pit", "--seeds", "2", "--out", str(tmp_path), "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    t = report["t_total"]
    assert {"learned", "dp_optimal", "best_threshold", "never_pit"} <= set(t)
    assert report["dnf"]["never_pit"] and report["dnf"]["learned_seeds"] == 0
    assert t["dp_optimal"] <= t["best_threshold"] <= t["never_pit"]
    assert report["gap_to_dp"] < 0.01  # the fast preset finds the optimum on these seeds
    assert report["steps_per_s"] > 0 and report["wall_s"] > 0

    config = pit_train.preset("fast")
    template = PitMLP(hidden=config.hidden).init(jax.random.PRNGKey(0), jnp.zeros(config.env.obs_dim))
    params, meta = export.load_params(tmp_path / "pit.npz", template=template)
    assert meta["network"]["hidden"] == list(config.hidden) and meta["seeds"] == 2
    assert meta["config"]["env"]["reward_mode"] == "race_time"
    result = pit_train.evaluate(config, params, strategy.default_lap_table())
    assert float(result.t_total) == pytest.approx(min(report["learned_per_seed"]), rel=1e-6)


# ------------------------------------------------------------------------------------------ slow checks
@pytest.mark.slow
@pytest.mark.parametrize("reward", ["race_time"])
def test_fast_preset_reaches_dp_over_eight_seeds(reward):
    config = pit_train.preset("fast", reward)
    table = strategy.default_lap_table()
    runner, _ = jax.jit(jax.vmap(pit_train.make_train(config)))(jax.random.split(jax.random.PRNGKey(7), 8))
    races = jax.jit(lambda p: pit_train.compare(config, p, table))(runner.train_state.params)
    learned = float(np.mean(races["learned"].t_total))
    assert learned <= 1.01 * float(races["dp_optimal"].t_total)
    assert learned <= float(races["best_threshold"].t_total) + 1e-3


@pytest.mark.slow
def test_paper_reward_as_printed_pits_every_lap():
    """Eq. 5 as printed pays +50 for every healthy stop: the policy learns to box each lap."""
    config = dataclasses.replace(pit_train.preset("fast", "paper"), num_updates=20)
    runner, _ = jax.jit(pit_train.make_train(config))(jax.random.PRNGKey(0))
    result = pit_train.evaluate(config, runner.train_state.params, strategy.synthetic_lap_table())
    assert int(result.stops) >= config.env.race_laps - 1
