"""The one training loop (jaxrace.learn.loop) on a trivial chunk: rows and callbacks, stop after a saved chunk,
resume to the same result, refusal of another run's state; and the face's callbacks (metrics file, TensorBoard)."""

import json

import jax
import jax.numpy as jnp
import pytest

from jaxrace.errors import ResumeError
from jaxrace.learn import loop


@jax.jit
def chunk(runner, scale, index):
    """Two 'updates' per chunk: the runner counts, the metric is the running total times a traced scale."""
    def body(total, _):
        total = total + 1.0
        return total, {"value": total * scale}

    return jax.lax.scan(body, runner, None, 2)


def phases(scale=1.0):
    scale = jnp.float32(scale)
    return [loop.Phase("warm", 4, 2, chunk, (scale,)), loop.Phase("main", 6, 2, chunk, (scale,),
                                                                  prepare=lambda r: r + 100.0)]


class Recorder:
    def __init__(self):
        self.events = []

    def on_start(self, total, done, history):
        self.events.append(("start", total, done, len(history)))

    def on_chunk(self, row, runner):
        self.events.append(("chunk", row["phase"], row["update"], float(runner)))

    def on_phase_end(self, phase, runner):
        self.events.append(("end", phase))


class StopAfter:
    def __init__(self, chunks):
        self.left = chunks

    def on_chunk(self, row, runner):
        self.left -= 1

    def __call__(self):
        return self.left <= 0


def test_rows_callbacks_and_phase_order():
    recorder = Recorder()
    result = loop.run(phases(), jnp.float32(0.0), decisions_per_update=10, callbacks=[recorder])
    assert float(result.runner) == 110.0  # 4 updates, +100 at the main phase's start, 6 updates
    assert result.updates == 10 and [r["update"] for r in result.history] == [2, 4, 6, 8, 10]
    assert [r["phase"] for r in result.history] == ["warm"] * 2 + ["main"] * 3
    assert result.history[0]["value"] == 1.5 and result.history[0]["decisions"] == 20
    assert recorder.events[0] == ("start", 10, 0, 0)
    assert ("end", "warm") in recorder.events and recorder.events[-1] == ("end", "main")


def test_stop_then_resume_gives_the_uninterrupted_result(tmp_path):
    path = tmp_path / "resume.npz"
    whole = loop.run(phases(), jnp.float32(0.0), decisions_per_update=1)
    stop = StopAfter(3)
    with pytest.raises(KeyboardInterrupt):
        loop.run(phases(), jnp.float32(0.0), decisions_per_update=1, resume_path=path, identity={"seed": 0},
                 callbacks=[stop], should_stop=stop)
    assert loop.read_position(path)["at"]["chunk"] == 1  # phase main, its first chunk
    recorder = Recorder()
    resumed = loop.run(phases(), jnp.float32(0.0), decisions_per_update=1, resume_path=path, identity={"seed": 0},
                       resume=True, callbacks=[recorder])
    assert float(resumed.runner) == float(whole.runner)
    assert [r["update"] for r in resumed.history] == [2, 4, 6, 8, 10]
    assert recorder.events[0] == ("start", 10, 6, 3)  # the saved rows come back to the callbacks
    with pytest.raises(ResumeError, match="another run"):
        loop.run(phases(), jnp.float32(0.0), decisions_per_update=1, resume_path=path, identity={"seed": 1},
                 resume=True)
    with pytest.raises(ResumeError, match="nothing to resume"):
        loop.run(phases(), jnp.float32(0.0), decisions_per_update=1, resume_path=tmp_path / "none.npz",
                 resume=True)


def test_metrics_file_and_tensorboard_callbacks(tmp_path):
    from jaxrace.cli.progress import MetricsFile, TensorBoard

    pytest.importorskip("tensorboardX")
    metrics = MetricsFile(tmp_path / "metrics.jsonl")
    board = TensorBoard(tmp_path / "tb", prefix="probe/")
    loop.run(phases(), jnp.float32(0.0), decisions_per_update=1, callbacks=[metrics, board])
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [2, 4, 6, 8, 10]
    events = list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
    import struct

    from tensorboardX.proto import event_pb2  # read back: one scalar per row for each number

    data, tags = events[0].read_bytes(), []
    while data:
        length = struct.unpack("<Q", data[:8])[0]
        event = event_pb2.Event.FromString(data[12:12 + length])
        tags += [(v.tag, event.step, round(v.simple_value, 3)) for v in event.summary.value]
        data = data[12 + length + 4:]
    assert ("probe/value", 2, 1.5) in tags and ("probe/value", 10, 109.5) in tags
