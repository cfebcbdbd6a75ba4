"""Parameter export: round trip, strict loading, atomic and non-clobbering writes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxrace.io import export


def params():
    return {"params": {"actor": {"Dense_0": {"kernel": np.arange(6, dtype=np.float32).reshape(2, 3),
                                             "bias": np.zeros(3, np.float32)}},
                       "critic_head": {"bias": np.ones(1, np.float32)}}}


def test_round_trip_keeps_paths_values_and_metadata(tmp_path):
    npz, meta_path = export.save_params(tmp_path / "pit", params(), {"seed": 3, "config": {"hidden": [2]}})
    assert npz.name == "pit.npz" and meta_path.name == "pit.json"
    with np.load(npz) as archive:
        assert sorted(archive.files) == ["params/actor/Dense_0/bias", "params/actor/Dense_0/kernel",
                                         "params/critic_head/bias"]
    loaded, meta = export.load_params(tmp_path / "pit.npz", template=params())
    np.testing.assert_array_equal(loaded["params"]["actor"]["Dense_0"]["kernel"],
                                  params()["params"]["actor"]["Dense_0"]["kernel"])
    assert meta["seed"] == 3 and meta["config"] == {"hidden": [2]}
    assert meta["arrays"]["params/actor/Dense_0/kernel"] == {"shape": [2, 3], "dtype": "float32"}
    assert {"jax", "flax"} <= set(meta["versions"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pit.json", "pit.npz"]  # no temp files left


def test_never_overwrites_without_force(tmp_path):
    export.save_params(tmp_path / "pit", params(), {})
    with pytest.raises(FileExistsError):
        export.save_params(tmp_path / "pit", params(), {})
    changed = params()
    changed["params"]["critic_head"]["bias"] = np.full(1, 7, np.float32)
    export.save_params(tmp_path / "pit", changed, {}, force=True)
    loaded, _ = export.load_params(tmp_path / "pit")
    assert float(loaded["params"]["critic_head"]["bias"][0]) == 7


def _write_npz(path, arrays):
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)


@pytest.mark.parametrize(
    "tamper, message",
    [
        (lambda flat: flat.pop("params/critic_head/bias"), "missing arrays"),
        (lambda flat: flat.update({"params/extra": np.zeros(1, np.float32)}), "unexpected arrays"),
        (lambda flat: flat.update({"params/critic_head/bias": np.ones(2, np.float32)}), "shape"),
        (lambda flat: flat.update({"params/critic_head/bias": np.ones(1, np.float64)}), "dtype"),
    ],
)
def test_strict_load_names_the_problem(tmp_path, tamper, message):
    npz, _ = export.save_params(tmp_path / "pit", params(), {})
    flat = export.flatten_params(params())
    tamper(flat)
    _write_npz(npz, flat)
    with pytest.raises(export.ExportError, match=message):
        export.load_params(npz)


def test_template_mismatch_is_an_error(tmp_path):
    export.save_params(tmp_path / "pit", params(), {})
    template = params()
    template["params"]["actor"]["Dense_0"]["kernel"] = np.zeros((2, 4), np.float32)
    with pytest.raises(export.ExportError, match="vs the network"):
        export.load_params(tmp_path / "pit", template=template)


def test_non_npz_and_missing_files_are_clear_errors(tmp_path):
    npz, meta = export.save_params(tmp_path / "pit", params(), {})
    npz.write_bytes(b"not a zip archive")
    with pytest.raises(export.ExportError, match="not an npz"):
        export.load_params(npz)
    meta.write_text("{")
    with pytest.raises(export.ExportError, match="not valid JSON"):
        export.load_params(npz)
    meta.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(export.ExportError, match="metadata"):
        export.load_params(npz)
    with pytest.raises(export.ExportError, match="not found"):
        export.load_params(tmp_path / "absent")
