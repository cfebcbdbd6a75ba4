"""Resumable training state: a whole pytree (params, optimiser state, env states, keys) and the host loop's
position, in one npz written atomically, so a run killed at any moment resumes from its last complete chunk.

One file, not two: the position and the arrays must always come from the same chunk.
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import jax
import numpy as np

from jaxrace.errors import ExportError
from jaxrace.io.export import write_npz
from jaxrace.io.files import atomic_write

FORMAT = "jaxrace-state/1"


def _structure(treedef) -> str:
    """The tree's structure as text, without the memory addresses of static fields (e.g. the optimiser's
    functions in a TrainState), which differ from process to process."""
    return re.sub(r" at 0x[0-9a-fA-F]+", "", str(treedef))


def save_state(path: Path, tree, position: dict) -> None:
    """Write every leaf of `tree` and the JSON-able `position` to `path` (atomic)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    flat = {f"leaf_{i:05d}": np.asarray(leaf) for i, leaf in enumerate(leaves)}
    header = {"format": FORMAT, "treedef": _structure(treedef), "position": position}
    flat["header"] = np.frombuffer(json.dumps(header, sort_keys=True).encode(), np.uint8)
    atomic_write(Path(path), lambda handle: write_npz(handle, flat))


def read_position(path: Path) -> dict:
    """The position saved with a state, read without knowing the tree's structure."""
    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: no saved training state")
    try:
        with np.load(path, allow_pickle=False) as archive:
            header = json.loads(archive["header"].tobytes().decode())
    except (ValueError, OSError, KeyError, zipfile.BadZipFile) as err:
        raise ExportError(f"{path}: unreadable training state ({err})") from None
    if header.get("format") != FORMAT:
        raise ExportError(f"{path}: not a {FORMAT} file")
    return header["position"]


def _shape_dtype(leaf):
    if hasattr(leaf, "shape") and hasattr(leaf, "dtype"):  # arrays and jax.ShapeDtypeStruct
        return tuple(leaf.shape), np.dtype(leaf.dtype)
    array = np.asarray(leaf)
    return array.shape, array.dtype


def load_state(path: Path, template):
    """(tree shaped like `template`, position). `template` may hold arrays or jax.ShapeDtypeStructs (e.g.
    `jax.eval_shape` of the step that produced the saved state). Raises ExportError naming the problem if the
    file does not match it leaf for leaf (another config, another version of the code, a damaged file)."""
    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: no saved training state")
    try:
        with np.load(path, allow_pickle=False) as archive:
            flat = {name: archive[name] for name in archive.files}
        header = json.loads(flat.pop("header").tobytes().decode())
    except (ValueError, OSError, KeyError, zipfile.BadZipFile) as err:
        raise ExportError(f"{path}: unreadable training state ({err})") from None
    if header.get("format") != FORMAT:
        raise ExportError(f"{path}: not a {FORMAT} file")
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if header["treedef"] != _structure(treedef) or len(flat) != len(leaves):
        raise ExportError(f"{path}: saved state has another structure than this run's (config or code changed)")
    restored = []
    for i, leaf in enumerate(leaves):
        array = flat[f"leaf_{i:05d}"]
        shape, dtype = _shape_dtype(leaf)
        if array.shape != shape or array.dtype != dtype:
            raise ExportError(f"{path}: leaf {i} is {array.dtype}{list(array.shape)}, this run expects "
                              f"{dtype}{list(shape)}")
        restored.append(array)
    return jax.tree_util.tree_unflatten(treedef, restored), header["position"]
