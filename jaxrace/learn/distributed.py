"""Many seeds or one env batch as one program across devices and processes: the seed mesh, the env batch's
devices, per-seed keys as one global array, results gathered to every process, and jax.distributed start-up
(gloo collectives on CPU)."""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxrace.errors import ConfigError


def start_processes(coordinator: str | None = None, count: int | None = None, index: int | None = None) -> None:
    """jax.distributed.initialize from the arguments or the JAXRACE_* environment, if several processes are
    asked for (a no-op for one)."""
    coordinator = coordinator or os.environ.get("JAXRACE_COORDINATOR")
    count = count or int(os.environ.get("JAXRACE_NUM_PROCESSES", "1"))
    index = index if index is not None else int(os.environ.get("JAXRACE_PROCESS_ID", "0"))
    if count == 1 and coordinator is None:
        return
    if coordinator is None or count < 2 or not 0 <= index < count:
        raise ConfigError("several processes need a coordinator HOST:PORT, a process count N >= 2 and this "
                          "process's index K in [0, N)")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # cross-process collectives on CPU
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=count, process_id=index)


def seed_mesh(num_seeds: int, devices: int):
    """A 1-D mesh over the seed axis: with one process, as many host devices as divide the seeds (1 if none);
    with several, every device of every process (the seeds must divide over them)."""
    if jax.process_count() > 1:
        available = jax.devices()
        if num_seeds % len(available):
            raise ConfigError(f"{num_seeds} seeds must divide over the {len(available)} devices of "
                              f"{jax.process_count()} processes")
        return Mesh(np.array(available), ("seed",))
    available = jax.devices("cpu")[: max(1, devices)]
    count = max(d for d in range(1, len(available) + 1) if num_seeds % d == 0)
    return Mesh(available[:count], ("seed",))


def env_devices(wanted: int, num_envs: int) -> list:
    """The devices the env batch is split over: with several processes (jax.distributed) every device of
    every process (the envs must divide over them); with one, the first `wanted` CPU host devices if the
    envs divide over them, else one."""
    if jax.process_count() > 1:
        devices = jax.devices()
        if num_envs % len(devices):
            raise ConfigError(f"{num_envs} envs do not divide over the {len(devices)} devices of "
                              f"{jax.process_count()} processes")
        return devices
    devices = jax.devices("cpu")[: max(1, wanted)]
    return devices if num_envs % len(devices) == 0 else devices[:1]


def seed_keys(seed: int, num_seeds: int, mesh, repeat: int = 1):
    """The seeds' keys (tiled `repeat` times, once per hyperparameter value) as one global array sharded over
    the mesh (each process supplies its own shards)."""

    keys = np.tile(np.asarray(jax.random.split(jax.random.PRNGKey(seed), num_seeds)), (repeat, 1))
    return global_array(keys, mesh)


def global_array(values, mesh):

    sharding = NamedSharding(mesh, PartitionSpec("seed"))
    return jax.make_array_from_callback(values.shape, sharding, lambda index: values[index])


def gather(tree):
    """Every leaf of a (possibly multi-process) result as a full numpy array on every process."""

    if jax.process_count() == 1:
        return jax.tree_util.tree_map(np.asarray, tree)
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
