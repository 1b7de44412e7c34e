"""TensorBoard scalars and text of a run directory (`tb/`), written synchronously, so that what a run
logged before its checkpoint is on disk when the checkpoint is (`flush` returns after the
write; tensorboardX's `SummaryWriter` queues events for a thread, and a `kill -9` lost up to
its `flush_secs` of them).

Files are TensorBoard's own (`events.out.tfevents.*`: TFRecord framing of `Event` protocol
buffers, from tensorboardX's protos), one per process that logged; `read_scalars` reads them
back. A resume cuts the files to the steps its checkpoint covers (`keep_steps_upto`), each file
replaced atomically: the resumed process then logs the steps after it, and every (tag, step)
is in the directory once. TensorBoard's `purge_step` would only hide the later events from
TensorBoard itself (and it hid the checkpoint's own step where it was one too low).

Text summaries (TensorBoard's text plugin: a string tensor with plugin name "text", made by
tensorboardX's `summary.text`, so the tag gets its `/text_summary` suffix as with
`SummaryWriter.add_text`) carry the run's configuration (`markdown_table`), CleanRL's
"hyperparameters" table; `read_texts` reads them back.
"""
from __future__ import annotations

import os
import socket
import struct
import time
from pathlib import Path

from reil.data.atomic import atomic_write, make_dir, write_error

PREFIX = "events.out.tfevents."


def _crc(data: bytes) -> int:
    from tensorboardX.record_writer import masked_crc32c

    return masked_crc32c(data)


def _record(data: bytes) -> bytes:
    header = struct.pack("<Q", len(data))
    return header + struct.pack("<I", _crc(header)) + data + struct.pack("<I", _crc(data))


def read_records(path: Path) -> tuple[list[bytes], bool]:
    """The records of one event file and whether it ended cleanly (False: a record cut by a
    crash, or damaged, at the end; everything before it is returned)."""
    raw = Path(path).read_bytes()
    out, pos = [], 0
    while pos < len(raw):
        if pos + 12 > len(raw):
            return out, False
        header = raw[pos:pos + 8]
        (n,) = struct.unpack("<Q", header)
        (hcrc,) = struct.unpack("<I", raw[pos + 8:pos + 12])
        end = pos + 12 + n + 4
        if hcrc != _crc(header) or end > len(raw):
            return out, False
        data = raw[pos + 12:pos + 12 + n]
        if struct.unpack("<I", raw[end - 4:end])[0] != _crc(data):
            return out, False
        out.append(data)
        pos = end
    return out, True


def event_files(logdir: Path) -> list[Path]:
    d = Path(logdir)
    if not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if p.name.startswith(PREFIX) and not p.name.endswith(".tmp"))


def _values(logdir: Path):
    """`(step, Summary.Value)` of every summary value in `logdir`'s event files, in file then write order."""
    from tensorboardX.proto.event_pb2 import Event

    for p in event_files(logdir):
        for data in read_records(p)[0]:
            ev = Event.FromString(data)
            for v in ev.summary.value:
                yield int(ev.step), v


def read_scalars(logdir: Path) -> list[tuple[str, int, float]]:
    """Every scalar `(tag, step, value)` in `logdir`'s event files, in file then write order."""
    return [(v.tag, step, float(v.simple_value)) for step, v in _values(logdir)
            if v.WhichOneof("value") == "simple_value"]


def read_texts(logdir: Path) -> list[tuple[str, int, str]]:
    """Every text summary `(tag, step, text)` (tags with their `/text_summary` suffix)."""
    return [(v.tag, step, b"".join(v.tensor.string_val).decode("utf-8")) for step, v in _values(logdir)
            if v.metadata.plugin_data.plugin_name == "text"]


TEXT_SUFFIX = "/text_summary"  # what tensorboardX's summary.text appends to a text tag


def markdown_table(params: dict) -> str:
    """CleanRL's hyper-parameter table, `|param|value|` a row per entry; nested dicts flattened
    to dotted names (`supervisor.expert`), lists and the rest as JSON."""
    import json

    def flat(d: dict, prefix: str = ""):
        for k, v in d.items():
            if isinstance(v, dict) and v:
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v if isinstance(v, str) else json.dumps(v)

    esc = lambda x: str(x).replace("|", "\\|").replace("\n", " ")  # noqa: E731 - a cell on one line
    return "|param|value|\n|-|-|\n" + "\n".join(f"|{esc(k)}|{esc(v)}|" for k, v in flat(params))


def keep_steps_upto(logdir: Path, last_step: int) -> None:
    """Drop every event after `last_step` (all of them for `last_step < 0`), and any record cut
    by a crash; a file left with no scalar is removed."""
    from tensorboardX.proto.event_pb2 import Event

    for p in event_files(logdir):
        records, clean = read_records(p)
        events = [Event.FromString(r) for r in records]
        keep = [r for r, ev in zip(records, events) if not ev.HasField("summary") or ev.step <= last_step]
        if clean and len(keep) == len(records):
            continue
        _rewrite(p, keep)
    for p in Path(logdir).glob(PREFIX + "*.tmp") if Path(logdir).is_dir() else ():
        p.unlink(missing_ok=True)  # a replacement cut by a kill


def drop_points(logdir: Path, prefix: str, step: int) -> None:
    """Remove the events of tags starting with `prefix` at `step` from the files that hold
    nothing else (written by one command, e.g. `reil eval`, which logs only `eval/*`), so that
    a command repeated at the same step replaces its points. Files a run appends to are never
    touched (a training process may be writing them)."""
    from tensorboardX.proto.event_pb2 import Event

    for p in event_files(logdir):
        records, _ = read_records(p)
        events = [Event.FromString(r) for r in records]
        tags = {v.tag for ev in events for v in ev.summary.value}
        if not tags or not all(t.startswith(prefix) for t in tags):
            continue
        keep = [r for r, ev in zip(records, events) if not ev.HasField("summary") or ev.step != step]
        if len(keep) == len(records):
            continue
        _rewrite(p, keep)


def _rewrite(p: Path, keep: list) -> None:
    """Replace an event file by the records `keep`, atomically; a file left with no summary
    (only its file-version event) is removed."""
    from tensorboardX.proto.event_pb2 import Event

    if not any(Event.FromString(r).HasField("summary") for r in keep):
        try:
            p.unlink()
        except OSError as e:
            raise write_error(p, e) from None
        return
    atomic_write(p, b"".join(_record(r) for r in keep))


class ScalarWriter:
    """Appends scalar (and text) events to one new event file of `logdir` (created on the first write)."""

    def __init__(self, logdir: Path):
        self.logdir = Path(logdir)
        self.path: Path | None = None
        self._fd: int | None = None
        self._texts: set[str] | None = None  # text tags in the directory, read on the first `has_text`

    def _open(self) -> None:
        from tensorboardX.proto.event_pb2 import Event

        from reil.data.atomic import _open as open_output

        make_dir(self.logdir)
        name = f"{PREFIX}{int(time.time()):010d}.{socket.gethostname()}.{os.getpid()}"
        self.path = self.logdir / name
        n = 0
        while self.path.exists():  # a second writer of this process within the same second
            n += 1
            self.path = self.logdir / f"{name}.{n}"
        try:
            self._fd = open_output(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
        except OSError as e:
            raise write_error(self.path, e) from None
        self._write(Event(wall_time=time.time(), file_version="brain.Event:2").SerializeToString())

    def _write(self, data: bytes) -> None:
        from reil.data.atomic import _write_fd

        rec = _record(data)
        size = os.fstat(self._fd).st_size
        try:
            _write_fd(self._fd, rec)
        except OSError as e:
            try:
                os.ftruncate(self._fd, size)
            except OSError:  # pragma: no cover
                pass
            raise write_error(self.path, e) from None

    def add_scalars(self, scalars: dict, step: int) -> None:
        from tensorboardX.proto.event_pb2 import Event
        from tensorboardX.proto.summary_pb2 import Summary

        if self._fd is None:
            self._open()
        now = time.time()
        for k, v in scalars.items():
            ev = Event(wall_time=now, step=int(step), summary=Summary(value=[Summary.Value(tag=k, simple_value=float(v))]))
            self._write(ev.SerializeToString())

    def add_text(self, tag: str, text: str, step: int) -> None:
        """A text summary (TensorBoard's Text tab), under `tag + "/text_summary"`."""
        from tensorboardX.proto.event_pb2 import Event
        from tensorboardX.summary import text as text_summary

        if self._fd is None:
            self._open()
        self._write(Event(wall_time=time.time(), step=int(step), summary=text_summary(tag, text)).SerializeToString())
        if self._texts is not None:
            self._texts.add(tag + TEXT_SUFFIX)

    def has_text(self, tag: str) -> bool:
        """Whether the directory holds a text summary `tag` (by any writer, this one included)."""
        if self._texts is None:
            self._texts = {t for t, _, _ in read_texts(self.logdir)}
        return tag + TEXT_SUFFIX in self._texts

    def flush(self) -> None:
        """Writes are unbuffered: after `add_scalars` they are in the file; this makes them durable."""
        if self._fd is not None:
            try:
                os.fsync(self._fd)
            except OSError as e:
                raise write_error(self.path, e) from None

    def close(self) -> None:
        if self._fd is not None:
            try:
                self.flush()
            finally:
                os.close(self._fd)
                self._fd = None
