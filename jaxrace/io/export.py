"""Trained parameters on disk: `NAME.npz` (one array per flattened param path) + `NAME.json` (metadata).

The metadata records the config, every array's shape and dtype, the seed, the jax/flax versions and the git
commit of the code. The npz bytes depend on the arrays alone (fixed member order and timestamps), so the same
seed and config give a byte-identical file.
Loading is strict: a missing or extra array, a wrong shape or dtype, or a file that is not an npz archive
raises `ExportError` with a message that names the problem. Writes are atomic (jaxrace.io.files) and never
replace an existing file unless `force=True`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from jaxrace.errors import ExportError
from jaxrace.io.files import atomic_write

FORMAT = "jaxrace-params/1"
_SEPARATOR = "/"


# ----------------------------------------------------------------------------------------- flattening
def flatten_params(tree: Mapping[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
    """Nested dicts of arrays -> {"params/actor/Dense_0/kernel": array}."""
    flat: dict[str, np.ndarray] = {}
    for name, value in tree.items():
        name = str(name)
        if not name or _SEPARATOR in name:
            raise ExportError(f"param name {name!r} cannot be stored (empty or contains {_SEPARATOR!r})")
        path = f"{prefix}{_SEPARATOR}{name}" if prefix else name
        if isinstance(value, Mapping):
            flat.update(flatten_params(value, path))
        else:
            flat[path] = np.asarray(value)
    return flat


def unflatten_params(flat: Mapping[str, np.ndarray]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for path, value in flat.items():
        node = tree
        *parents, leaf = path.split(_SEPARATOR)
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return tree


def _spec(flat: Mapping[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    return {path: {"shape": list(array.shape), "dtype": str(array.dtype)} for path, array in sorted(flat.items())}


def versions() -> dict[str, str]:
    import flax
    import jax

    return {"jax": jax.__version__, "flax": flax.__version__, "numpy": np.__version__}


def git_commit() -> str | None:
    """The commit of the checkout this code runs from (with '+dirty' if it has changes), or None."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "") if commit else None


def write_npz(handle, flat: Mapping[str, np.ndarray]) -> None:
    """An uncompressed npz whose bytes depend only on the arrays: sorted members, a fixed timestamp."""
    with zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_STORED) as archive:
        for name in sorted(flat):
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            with archive.open(info, "w") as member:
                array = np.asarray(flat[name])  # (not ascontiguousarray: it turns a 0-d array into 1-d)
                np.lib.format.write_array(member, np.array(array, order="C", copy=not array.flags.c_contiguous),
                                          allow_pickle=False)


def config_to_dict(config: Any) -> Any:
    """Frozen dataclass configs (nested) -> JSON-ready dicts; tuples become lists."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {field.name: config_to_dict(getattr(config, field.name)) for field in dataclasses.fields(config)}
    if isinstance(config, (tuple, list)):
        return [config_to_dict(item) for item in config]
    return config


# ---------------------------------------------------------------------------------------------- paths
def paths_for(path: str | os.PathLike) -> tuple[Path, Path]:
    """`runs/pit` or `runs/pit.npz` -> (runs/pit.npz, runs/pit.json)."""
    path = Path(path)
    stem = path.with_suffix("") if path.suffix == ".npz" else path
    return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")


def save_params(
    path: str | os.PathLike,
    params: Mapping[str, Any],
    metadata: Mapping[str, Any] | None = None,
    *,
    force: bool = False,
) -> tuple[Path, Path]:
    """Write params (+ metadata) to `path`.npz / `path`.json; returns both paths.

    `metadata` should hold at least the run's config and seed; the format tag, array specs and versions
    are added here. Raises FileExistsError if either file exists and not `force`.
    """
    npz_path, json_path = paths_for(path)
    if not force:
        for existing in (npz_path, json_path):
            if existing.exists():
                raise FileExistsError(f"{existing} exists (pass force=True to replace it)")
    flat = flatten_params(params)
    if not flat:
        raise ExportError("no parameters to save")
    meta = dict(metadata or {})
    meta.update({"format": FORMAT, "arrays": _spec(flat), "versions": versions()})
    meta.setdefault("git_commit", git_commit())
    text = json.dumps(meta, indent=2, sort_keys=True, default=float) + "\n"
    atomic_write(npz_path, lambda handle: write_npz(handle, flat))
    atomic_write(json_path, lambda handle: handle.write(text.encode()))
    return npz_path, json_path


def load_metadata(path: str | os.PathLike) -> dict[str, Any]:
    _, json_path = paths_for(path)
    try:
        meta = json.loads(json_path.read_text())
    except FileNotFoundError:
        raise ExportError(f"{json_path}: metadata file not found") from None
    except json.JSONDecodeError as err:
        raise ExportError(f"{json_path}: not valid JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or not isinstance(meta.get("arrays"), dict):
        raise ExportError(f"{json_path}: not a {FORMAT} metadata file")
    return meta


def _check(flat: Mapping[str, np.ndarray], expected: Mapping[str, Mapping[str, Any]], source: str) -> None:
    missing = sorted(set(expected) - set(flat))
    extra = sorted(set(flat) - set(expected))
    if missing or extra:
        raise ExportError(f"{source}: missing arrays {missing}, unexpected arrays {extra}")
    for name, spec in expected.items():
        array = flat[name]
        if list(array.shape) != list(spec["shape"]):
            raise ExportError(f"{source}: {name} has shape {list(array.shape)}, expected {list(spec['shape'])}")
        if str(array.dtype) != spec["dtype"]:
            raise ExportError(f"{source}: {name} has dtype {array.dtype}, expected {spec['dtype']}")


def load_params(
    path: str | os.PathLike, template: Mapping[str, Any] | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read (params, metadata). The arrays must match the metadata's specs exactly and, when given, the
    `template` params (e.g. a fresh `network.init`) path for path, shape for shape, dtype for dtype."""
    npz_path, _ = paths_for(path)
    meta = load_metadata(path)
    if not npz_path.is_file():
        raise ExportError(f"{npz_path}: parameter file not found")
    if not zipfile.is_zipfile(npz_path):
        raise ExportError(f"{npz_path}: not an npz archive")
    try:
        with np.load(npz_path, allow_pickle=False) as archive:
            flat = {name: archive[name] for name in archive.files}
    except (ValueError, OSError, zipfile.BadZipFile) as err:
        raise ExportError(f"{npz_path}: unreadable npz archive ({err})") from None
    _check(flat, meta["arrays"], str(npz_path))
    if template is not None:
        _check(flat, _spec(flatten_params(template)), f"{npz_path} vs the network")
    return unflatten_params(flat), meta
