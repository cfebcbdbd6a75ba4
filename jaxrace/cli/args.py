"""What every command shares: the usage error, flag types and parsers, the output-folder check, --json."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit code 2."""


def emit_json(obj) -> None:
    """Print one JSON object as the last line of stdout."""
    sys.stdout.flush()
    print(json.dumps(obj, sort_keys=True, default=float), flush=True)


def check_out_dir(path, flag: str = "--out") -> None:
    """Refuse (UsageError) an output folder that cannot be made or written, before anything compiles: the
    path or one of its parents is a file, or the nearest existing parent is not writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {path} exists and is not a folder")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{flag} {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: no permission to write in {parent}")


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def parse_seeds(text: str) -> list[int]:
    """'1000-1019' or '3,5,8' (or a mix: '1,4-6')."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                lo, hi = part.split("-", 1)
                lo, hi = int(lo), int(hi)
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            elif part.strip():
                seeds.append(int(part))
    except ValueError:
        raise UsageError(f"--seeds must look like 1000-1019 or 3,5,8, got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise UsageError(f"--seeds must name at least one seed >= 0, got {text!r}")
    return seeds


def export_stem(text: str, flag: str) -> Path:
    """The stem of an export named as STEM, STEM.npz or STEM.json; both files must exist."""
    path = Path(text)
    stem = path.with_suffix("") if path.suffix in (".npz", ".json") else path
    if not stem.with_suffix(".npz").is_file():
        raise UsageError(f"{flag}: no file {stem.with_suffix('.npz')}")
    if not stem.with_suffix(".json").is_file():
        raise UsageError(f"{flag}: no metadata file {stem.with_suffix('.json')} beside the .npz")
    return stem


def parse_levels(text: str, name: str) -> list[float]:
    try:
        levels = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{name} must be comma-separated numbers, got {text!r}") from None
    if len(levels) < 2 or any(b <= a for a, b in zip(levels, levels[1:])) or levels[0] < 0 or levels[-1] > 1:
        raise UsageError(f"{name} must hold >= 2 strictly ascending levels in [0, 1], got {text!r}")
    return levels


def parse_thresholds(text: str) -> tuple:
    if not text.strip():
        return ()
    try:
        values = tuple(float(t) for t in text.split(","))
    except ValueError:
        raise UsageError(f"--thresholds must be comma-separated numbers in (0, 1), got {text!r}") from None
    if any(not 0.0 < t < 1.0 for t in values):
        raise UsageError(f"--thresholds must lie in (0, 1), got {text!r}")
    return values


def parse_rates(text, default: float) -> list[float]:
    """--lr '3e-3,6e-3' -> [0.003, 0.006]; none given: the preset's rate."""
    if not text:
        return [default]
    try:
        rates = [float(x) for x in text.split(",")]
    except ValueError:
        raise UsageError(f"--lr must be comma-separated positive numbers, got {text!r}") from None
    if any(not r > 0 for r in rates):
        raise UsageError(f"--lr must be comma-separated positive numbers, got {text!r}")
    return rates


def figures():
    """The viz face's figures, or None without the viz extra (runs and reports are still written, without plots).
    jaxrace.viz imports its libraries only when it draws, so their presence is checked here."""
    import importlib.util

    missing = [name for name in ("matplotlib", "imageio", "PIL") if importlib.util.find_spec(name) is None]
    if missing:
        print(f"plots skipped (no {', '.join(missing)}); install the viz extra: pip install -e '.[viz]'",
              file=sys.stderr)
        return None
    from jaxrace.viz import Figures

    return Figures()
