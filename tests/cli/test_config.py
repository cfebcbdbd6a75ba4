"""Every config field by one dotted name: `jaxrace config show`, `train --set FIELD=VALUE`, `train --config FILE`
(TOML or a run's train.json), with errors that name the field."""

import dataclasses
import json
import tomllib

import pytest

from jaxrace import cli
from jaxrace.errors import ConfigError
from jaxrace.io.export import config_to_dict
from jaxrace.learn import overrides, presets
from jaxrace.learn.driver import DriverConfig


def test_config_show_prints_toml_that_reads_back_as_the_preset(capsys):
    assert cli.main(["config", "show", "racing"]) == 0
    text = capsys.readouterr().out
    assert "teacher_line = \"min_curvature\"" in text and "[ppo]" in text and "[track]" in text
    read = overrides.from_mapping(DriverConfig(), tomllib.loads(text))
    assert read == presets.driver_preset("racing")
    assert cli.main(["config", "show", "stints", "--layer", "pit", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert shown["config"]["stint"]["race_laps"] == 25


def test_every_preset_is_a_shipped_file_that_builds_on_its_base():
    from pathlib import Path

    folder = Path(presets.__file__).resolve().parents[1] / "data" / "presets"
    assert sorted(p.stem for p in (folder / "driver").glob("*.toml")) == sorted(presets.DRIVER_PRESETS)
    assert sorted(p.stem for p in (folder / "joint").glob("*.toml")) == sorted(presets.JOINT_PRESETS)
    racing, long = presets.driver_preset("racing"), presets.driver_preset("long")
    assert long == dataclasses.replace(racing, imitation_updates=3000, num_updates=900, slide_cost=2.0,
                                       steer_bound=0.67)  # long.toml: base = "racing" and four fields
    assert presets.driver_preset("default") == DriverConfig()
    with pytest.raises(ConfigError, match="racing"):
        presets.driver_preset("racin")


def test_every_field_of_the_driver_and_ppo_configs_has_a_one_line_doc(capsys):
    from jaxrace.learn.ppo import PPOConfig

    for cls in (DriverConfig, PPOConfig):
        docs = overrides.field_docs(cls)
        leaves = [f.name for f in dataclasses.fields(cls) if not dataclasses.is_dataclass(getattr(cls(), f.name))]
        assert [name for name in leaves if not docs.get(name)] == [], cls.__name__
        assert all(len(doc) <= 104 for doc in docs.values())
    assert cli.main(["config", "show", "tiny"]) == 0
    assert "# physics steps per decision\naction_repeat = 4" in capsys.readouterr().out


def test_set_parses_by_the_field_type_and_reaches_nested_configs():
    config = overrides.set_fields(presets.driver_preset("default"), [
        "teacher_line=min_curvature", "ppo.clip_eps=0.1", "num_envs=16", "random_compounds=true",
        "start_fuel=0.5,0.9", "teacher_sight=80", "track.half_width=8"])
    assert (config.teacher_line, config.ppo.clip_eps, config.num_envs, config.random_compounds) == \
        ("min_curvature", 0.1, 16, True)
    assert config.start_fuel == (0.5, 0.9) and config.teacher_sight == 80.0 and config.track.half_width == 8.0
    assert overrides.set_fields(config, ["teacher_sight=none"]).teacher_sight is None
    assert len(overrides.flat_fields(config)) > 60  # every leaf, the nested ones included


@pytest.mark.parametrize("setting, named", [
    ("teacher_linee=x", "teacher_line"),  # a typo: the close match is named
    ("ppo.clip_epss=0.1", "ppo.clip_eps"),
    ("ppo.clip_eps=abc", "ppo.clip_eps"),
    ("ppo.clip_eps=-1", "clip_eps"),  # out of range: the config's own check
    ("num_envs=3.5", "num_envs"),
    ("ppo=1", "group of fields"),
    ("no-equals-sign", "FIELD=VALUE"),
])
def test_a_bad_setting_names_the_field(setting, named):
    with pytest.raises(ConfigError, match=named):
        overrides.set_fields(presets.driver_preset("default"), [setting])


def test_train_with_a_bad_set_exits_2_before_anything_compiles(tmp_path, capsys):
    assert cli.main(["train", "driver", "--preset", "tiny", "--out", str(tmp_path / "d"),
                     "--set", "ppo.clip_epss=0.1"]) == 2
    assert "ppo.clip_eps" in capsys.readouterr().err
    assert cli.main(["train", "pit", "--preset", "fast", "--out", str(tmp_path / "p"), "--set", "env.race_laps=0"]) == 2
    assert "race_laps" in capsys.readouterr().err
    assert cli.main(["train", "driver", "--out", str(tmp_path / "d"), "--config", str(tmp_path / "none.toml")]) == 2
    assert not (tmp_path / "d" / "driver.npz").exists()


def test_a_train_json_config_reruns_the_run_s_config(tmp_path):
    """A run's train.json records config_to_dict of its resolved config: read back, it is that config."""
    ran = dataclasses.replace(presets.driver_preset("tiny"), num_updates=7, teacher_line="min_curvature")
    path = tmp_path / "train.json"
    path.write_text(json.dumps({"config": config_to_dict(ran), "seed": 0}))
    from jaxrace.cli.config import read_config_file

    assert overrides.from_mapping(DriverConfig(), read_config_file(path)) == ran
    exported = overrides.from_mapping(DriverConfig(), read_config_file("experiments/pretrained/racing/driver.json"))
    assert (exported.teacher_line, exported.steer_grip, exported.view_metres) == ("min_curvature", 1.5, 110.0)
    with pytest.raises(ConfigError, match="num_envs must be a"):
        overrides.from_mapping(DriverConfig(), {"num_envs": "many"})
