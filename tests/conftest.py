"""Test-wide settings: a persistent XLA compilation cache so reruns skip most compile time."""

import os

import jax
import pytest

jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get("JAX_COMPILATION_CACHE_DIR", os.path.expanduser("~/.cache/jaxrace/jax")),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """One tiny `jaxrace train driver` run (a few seconds of training) shared by the tests of a worker."""
    from jaxrace import cli

    out = tmp_path_factory.mktemp("driver")
    argv = ["train", "driver", "--preset", "tiny", "--out", str(out), "--eval-seeds", "1000", "--eval-laps", "1",
            "--validation-seeds", "2000", "--census-seeds", "", "--json"]
    assert cli.main(argv) == 0
    return out
