"""The one host loop around compiled training chunks, for every trainer (driver, joint, anything after them).

Per phase: compile its chunk once, then call it chunk after chunk. After each chunk the loop saves the whole
training state and its own position (with the history of rows) to one resume file, then hands the chunk's row
to the callbacks (`on_chunk(row, runner)`, as Brax's `progress_fn`): progress bars, metrics files, TensorBoard
and checkpoints are callbacks the caller supplies. `should_stop()` is asked after every saved chunk (Ctrl-C):
the loop then raises KeyboardInterrupt, and a rerun with `resume=True` continues from the last saved chunk,
ending with the same parameters as a run never stopped.

Several processes (jax.distributed): every process runs the same loop on its shards of the runner (`place`
puts it on the devices of all of them); the resume file is gathered from all and written by process 0, and
every process resumes from it. Which callbacks run where is the caller's choice (files: process 0 only).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxrace.errors import ExportError, ResumeError
from jaxrace.io import checkpoint
from jaxrace.learn.distributed import gather


@dataclasses.dataclass(frozen=True)
class Phase:
    """One phase of a run: `updates` updates in chunks of `updates_per_chunk`.

    chunk: a jitted `chunk(runner, *args, chunk_index) -> (runner, metrics)`.
    prepare(runner) -> runner: run once when the phase starts (a fresh optimiser, say).
    summarise(metrics) -> {name: float}: the chunk's row (default: the mean of every metric; it blocks).
    """

    name: str
    updates: int
    updates_per_chunk: int
    chunk: Callable
    args: tuple = ()
    prepare: Callable = lambda runner: runner
    summarise: Callable | None = None

    @property
    def chunks(self) -> int:
        return -(-self.updates // self.updates_per_chunk)


class Callback:
    """What a callback may implement; each method is optional (the loop looks them up)."""

    def on_start(self, total_updates: int, done_updates: int, history: list[dict]) -> None: ...

    def on_chunk(self, row: dict, runner) -> None: ...

    def on_phase_end(self, phase: str, runner) -> None: ...

    def on_end(self, history: list[dict]) -> None: ...


@dataclasses.dataclass
class LoopResult:
    runner: Any
    history: list[dict]
    updates: int
    compile_s: float  # every phase's compile
    train_s: float  # the compiled chunks alone (throughput is measured over these)


def mean_metrics(metrics) -> dict:
    return {k: float(np.asarray(v).mean()) for k, v in metrics.items()}


def notify(callbacks, name: str, *args) -> None:
    """Call `name(*args)` on every callback that has it."""
    for callback in callbacks:
        method = getattr(callback, name, None)
        if method is not None:
            method(*args)


def read_position(path: Path) -> dict:
    """The loop position saved in a resume file."""
    if not Path(path).is_file():
        raise ResumeError(f"no {path} (nothing to resume; start without resuming)")
    try:
        return checkpoint.read_position(path)
    except ExportError as err:
        raise ResumeError(str(err)) from None


def run(phases: Sequence[Phase], runner, *, decisions_per_update: int, callbacks: Sequence = (),
        resume_path: Path | None = None, identity: dict | None = None, resume: bool = False,
        place: Callable = lambda runner: runner, should_stop: Callable[[], bool] = lambda: False) -> LoopResult:
    """Run the phases in order (see the module docstring). resume_path: where the state is saved after every
    chunk (None: not saved, no resume); identity: what a resumed run must share with the saved one (config,
    seed, ...); place(runner): put a runner's arrays where the compiled chunk expects them (sharding)."""
    start = time.perf_counter()
    at = {"phase": 0, "chunk": 0, "done_updates": 0, "compile_s": 0.0, "chunk_s": 0.0, "rows": 0}
    history: list[dict] = []
    identity = json.loads(json.dumps(identity or {}))
    if resume:
        if resume_path is None:
            raise ResumeError("resuming needs the path of a saved state")
        saved = read_position(resume_path)
        if saved.get("identity") != identity:
            raise ResumeError(f"{resume_path} was written by another run (config, seed, devices or warm start "
                              f"differ); start afresh")
        at, history = saved["at"], saved.get("history")
        if history is None or len(history) != at["rows"]:
            raise ResumeError(f"{resume_path} holds no history of its rows (written by an older version)")
    compile_s, chunk_s, done = at["compile_s"], at["chunk_s"], at["done_updates"]
    notify(callbacks, "on_start", sum(p.updates for p in phases), done, list(history))
    for phase_index, phase in enumerate(phases):
        if phase.updates == 0 or phase_index < at["phase"]:
            continue
        runner = place(phase.prepare(runner))
        first = 0
        if resume and phase_index == at["phase"]:
            # the saved state came out of this phase's chunk: its output's shapes are the template
            template = jax.eval_shape(lambda r, phase=phase: phase.chunk(r, *phase.args, 0)[0], runner)
            try:
                runner, _ = checkpoint.load_state(resume_path, template)
            except ExportError as err:
                raise ResumeError(str(err)) from None
            runner = place(jax.tree_util.tree_map(jax.numpy.asarray, runner))
            first = at["chunk"]
        t0 = time.perf_counter()
        compiled = phase.chunk.lower(runner, *phase.args, 0).compile()
        compile_s += time.perf_counter() - t0
        summarise = phase.summarise or mean_metrics
        for index in range(first, phase.chunks):
            t0 = time.perf_counter()
            runner, metrics = compiled(runner, *phase.args, index)
            # XLA may hand some leaves back laid out differently (e.g. empty arrays): re-place them so the
            # next call matches the compiled input shardings (a no-op for leaves already in place)
            runner = place(runner)
            metrics = summarise(metrics)  # blocks: the chunk's time is real
            wall = time.perf_counter() - t0
            chunk_s += wall
            done += phase.updates_per_chunk
            row = {"phase": phase.name, "update": done, "decisions": done * decisions_per_update,
                   "decisions_per_s": phase.updates_per_chunk * decisions_per_update / wall,
                   "wall_s": time.perf_counter() - start, **metrics}
            history.append(row)
            at = {"phase": phase_index, "chunk": index + 1, "done_updates": done, "compile_s": compile_s,
                  "chunk_s": chunk_s, "rows": len(history)}
            if resume_path is not None:
                state = gather(runner) if jax.process_count() > 1 else runner  # every process takes part
                if jax.process_index() == 0:
                    checkpoint.save_state(resume_path, state, {"identity": identity, "at": at, "history": history})
            notify(callbacks, "on_chunk", row, runner)
            if should_stop():  # this chunk is saved: leave now
                raise KeyboardInterrupt
        notify(callbacks, "on_phase_end", phase.name, runner)
    notify(callbacks, "on_end", history)
    return LoopResult(runner=runner, history=history, updates=done, compile_s=compile_s, train_s=chunk_s)
