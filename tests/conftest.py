"""Test-wide settings: a persistent XLA compilation cache so reruns skip most compile time."""

import os

import jax

jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get("JAX_COMPILATION_CACHE_DIR", os.path.expanduser("~/.cache/jaxrace/jax")),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
