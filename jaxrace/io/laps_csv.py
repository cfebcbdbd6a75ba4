"""The lap CSV of a human race (`jaxrace play` writes it, `jaxrace race --human` reads it):

    seed,lap,lap_time_s,fuel,tire,pitted,race_time_s

fuel and tire are the levels at the line (0..1), pitted is 1 when a stop was served during that lap, race_time_s
the race clock at the line (pit time included, as in the lap time).
"""

from __future__ import annotations

import csv
import io
import math

from jaxrace.errors import LapsFileError
from jaxrace.io.files import atomic_write_text

CSV_COLUMNS = ("seed", "lap", "lap_time_s", "fuel", "tire", "pitted", "race_time_s")




def write_laps_csv(path, seed: int, rows: list[dict]) -> None:
    """Write the lap rows atomically: a temp file beside `path`, then rename over it."""
    text = io.StringIO()
    w = csv.writer(text)
    w.writerow(CSV_COLUMNS)
    for r in rows:
        w.writerow([int(seed), int(r["lap"]), f"{r['lap_time_s']:.4f}", f"{r['fuel']:.5f}", f"{r['tire']:.5f}",
                    int(bool(r["pitted"])), f"{r['race_time_s']:.4f}"])
    atomic_write_text(path, text.getvalue())


def read_laps_csv(path) -> dict:
    """{"seed": int, "laps": [{"lap", "lap_time_s", "fuel", "tire", "pitted" (bool), "race_time_s"}, ...]}.

    LapsFileError (a ValueError, one line naming the file) for anything that is not a lap file of one human
    race: unreadable, empty, no laps, missing columns, a value that is not a number (or not a whole number for
    seed, lap and pitted), mixed seeds, laps not counting up from 1, negative times, fuel or tire outside 0..1.
    """
    name = str(path)
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames
            rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise LapsFileError(f"{name}: cannot read it as CSV ({err})") from None
    if not header:
        raise LapsFileError(f"{name}: empty file (expected the header {','.join(CSV_COLUMNS)})")
    header = [h.strip() for h in header]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise LapsFileError(f"{name}: missing column(s) {', '.join(missing)} (expected {','.join(CSV_COLUMNS)})")
    if not rows:
        raise LapsFileError(f"{name}: no laps (only the header)")

    def number(row, line, column, whole=False):
        text = (row.get(column) or "").strip()
        try:
            value = float(text)
        except ValueError:
            raise LapsFileError(f"{name} line {line}: {column} is not a number ({text!r})") from None
        if not math.isfinite(value):
            raise LapsFileError(f"{name} line {line}: {column} is not finite ({text!r})")
        if whole:
            if value != int(value):
                raise LapsFileError(f"{name} line {line}: {column} must be a whole number ({text!r})")
            return int(value)
        return value

    seeds, laps = set(), []
    for line, row in enumerate((dict(zip(header, r.values())) for r in rows), start=2):
        if None in row.values() or len(row) < len(header):
            raise LapsFileError(f"{name} line {line}: too few fields")
        seeds.add(number(row, line, "seed", whole=True))
        lap = {
            "lap": number(row, line, "lap", whole=True),
            "lap_time_s": number(row, line, "lap_time_s"),
            "fuel": number(row, line, "fuel"),
            "tire": number(row, line, "tire"),
            "pitted": number(row, line, "pitted", whole=True),
            "race_time_s": number(row, line, "race_time_s"),
        }
        if lap["lap"] != len(laps) + 1:
            raise LapsFileError(f"{name} line {line}: lap {lap['lap']}, expected {len(laps) + 1} "
                                f"(laps count up from 1)")
        if lap["pitted"] not in (0, 1):
            raise LapsFileError(f"{name} line {line}: pitted must be 0 or 1, got {lap['pitted']}")
        if not lap["lap_time_s"] > 0 or lap["race_time_s"] < lap["lap_time_s"] - 1e-3:
            raise LapsFileError(f"{name} line {line}: lap_time_s must be > 0 and at most race_time_s")
        for key in ("fuel", "tire"):
            if not 0.0 <= lap[key] <= 1.0:
                raise LapsFileError(f"{name} line {line}: {key} must be in 0..1, got {lap[key]}")
        lap["pitted"] = bool(lap["pitted"])
        laps.append(lap)
    if len(seeds) > 1:
        raise LapsFileError(f"{name}: laps from several track seeds {sorted(seeds)} (one race per file)")
    return {"seed": seeds.pop(), "laps": laps}
