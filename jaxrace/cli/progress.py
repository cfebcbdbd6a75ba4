"""The training loop's callbacks a person sees: a progress bar, `metrics.jsonl`, TensorBoard event files; and
Ctrl-C as a request to stop after the running chunk."""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
from pathlib import Path


class ProgressBar:
    """A tqdm bar over updates, its postfix a few figures of each chunk's row: {label: (row key, format)}."""

    def __init__(self, desc: str, postfix: dict | None = None, disable: bool = False, leave: bool = True):
        self.desc, self.postfix, self.disable, self.leave = desc, postfix or {}, disable, leave
        self.bar, self.last = None, 0

    def on_start(self, total_updates: int, done_updates: int, history) -> None:
        from tqdm import tqdm

        self.last = done_updates
        self.bar = tqdm(total=total_updates, initial=done_updates, desc=self.desc, unit="update", file=sys.stderr,
                        disable=self.disable, leave=self.leave)

    def on_chunk(self, row: dict, runner) -> None:
        self.bar.update(row["update"] - self.last)
        self.last = row["update"]
        self.bar.set_postfix({label: format(row[key], spec) for label, (key, spec) in self.postfix.items()
                              if key in row})

    def on_end(self, history) -> None:
        if self.bar is not None:
            self.bar.close()


class MetricsFile:
    """One JSON row per chunk in `path`; on a resumed run the file is rewritten with the rows kept so far."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def on_start(self, total_updates: int, done_updates: int, history) -> None:
        from jaxrace.io.files import atomic_write_text

        atomic_write_text(self.path, "".join(json.dumps(row) + "\n" for row in history))

    def on_chunk(self, row: dict, runner) -> None:
        with self.path.open("a") as handle:
            handle.write(json.dumps(row) + "\n")


class TensorBoard:
    """Every number of each chunk's row as a TensorBoard scalar (tensorboardX, the `tensorboard` extra), with the
    update as the step; `prefix/` groups the scalars of one layer. Non-finite values are skipped."""

    def __init__(self, logdir: Path, prefix: str = ""):
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(str(logdir))
        self.prefix = prefix

    def on_chunk(self, row: dict, runner) -> None:
        for key, value in row.items():
            # a NaN (e.g. lap time in a chunk that completed no lap) is left out, not logged as a warning
            if isinstance(value, (int, float)) and key != "update" and math.isfinite(value):
                self.writer.add_scalar(f"{self.prefix}{key}", value, row["update"])
        self.writer.flush()

    def on_end(self, history) -> None:
        self.writer.close()


class StopOnCtrlC:
    """Within the block, the first Ctrl-C (SIGINT) only asks to stop (`asked()` turns true: the loop finishes
    and saves its chunk, then stops); a second one interrupts at once. Outside the main thread: no handler."""

    def __enter__(self):
        self.flag = False
        self.previous = None
        if threading.current_thread() is threading.main_thread():
            def ask(signum, frame):
                if self.flag:
                    raise KeyboardInterrupt
                self.flag = True
                print("\nstopping after this chunk (Ctrl-C again to stop at once)", file=sys.stderr)

            self.previous = signal.signal(signal.SIGINT, ask)
        return self

    def asked(self) -> bool:
        return self.flag

    def __exit__(self, *exc):
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
        return False
