"""The package's one way to write a file: a reader sees the old file or the new one, never half
of one, and a failed write leaves the previous file and no temporary file behind.

- `atomic_write(path, data)` / `replacing(path)`: write a sibling `NAME.tmp`, fsync it, rename it
  over `path`, fsync the directory. On any failure the temporary file is removed and the error
  is raised; an `OSError` (ENOSPC, EROFS, EACCES, ...) comes out as `WriteError`, which names
  `path` (the CLI prints it as one line, `reil.cli.main`).
- `append_line(path, line)`: one `write` of a whole line at the end (O_APPEND), then fsync.
  If the write fails, the file is cut back to its previous length, so it never ends in half a
  line this process could have removed. A `kill -9` during the write can still leave a partial
  last line: `reil.data.rundir.RunDir.read_metrics` tolerates that line and no other.
- `make_dir(path)`: `mkdir -p` whose failure is a `WriteError` too.

A `kill -9` during a replacement leaves `NAME.tmp` behind (nothing can remove it); the next write
of `NAME` overwrites it, and a resumed run directory removes it (`RunDir.reconcile`).
"""
from __future__ import annotations

import errno as _errno
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

TMP_SUFFIX = ".tmp"


class WriteError(OSError):
    """An output file could not be written; `str()` is one line naming the file."""

    def __str__(self) -> str:
        return f"cannot write {self.filename}: {self.strerror or os.strerror(self.errno or 0)}"


def write_error(path: Path, e: OSError) -> WriteError:
    if isinstance(e, WriteError):
        return e
    code = e.errno if e.errno is not None else _errno.EIO
    return WriteError(code, e.strerror or str(e), str(path))


def _open(path: Path, flags: int) -> int:
    """`os.open` of an output file (with `_write_fd`, the fault-injection points of
    `tests/test_faults.py`: a full disk, a read-only file system)."""
    return os.open(path, flags, 0o644)


def _write_fd(fd: int, data: bytes) -> None:
    """Write all of `data` to `fd`."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def fsync_dir(path: Path) -> None:
    """Make a rename inside `path` durable (the directory entry itself is flushed)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - filesystems that cannot fsync a directory
        pass
    finally:
        os.close(fd)


def tmp_path(path: Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + TMP_SUFFIX)


def _remove(p: Path) -> None:
    try:
        p.unlink()
    except FileNotFoundError:
        pass
    except OSError:  # pragma: no cover - e.g. the directory became read-only meanwhile
        pass


@contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """`with replacing(path) as tmp:` fill the file `tmp` (any writer: h5py, matplotlib); on a
    clean exit it is fsynced and renamed over `path`. On any exception `tmp` is removed and the
    exception raised (an `OSError` as `WriteError` naming `path`); `path` is untouched."""
    path = Path(path)
    tmp = tmp_path(path)
    try:
        os.close(_open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC))  # an unwritable directory fails here
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        raise write_error(path, e) from None
    except BaseException:
        _remove(tmp)
        raise
    fsync_dir(path.parent)


def atomic_write(path: Path, data: bytes) -> None:
    """Replace `path` by `data` (see the module docstring)."""
    with replacing(path) as tmp:
        fd = _open(tmp, os.O_WRONLY | os.O_TRUNC)
        try:
            _write_fd(fd, data)
        finally:
            os.close(fd)


def append_line(path: Path, line: str) -> None:
    """Append one line (a newline is added) in one write, fsynced; on failure the file keeps its
    previous length and a `WriteError` naming `path` is raised."""
    path = Path(path)
    data = (line.rstrip("\n") + "\n").encode()
    try:
        fd = _open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    except OSError as e:
        raise write_error(path, e) from None
    try:
        size = os.fstat(fd).st_size
        try:
            _write_fd(fd, data)
            os.fsync(fd)
        except BaseException as e:
            try:
                os.ftruncate(fd, size)
            except OSError:  # pragma: no cover - nothing more can be done; a reader skips a partial last line
                pass
            if isinstance(e, OSError):
                raise write_error(path, e) from None
            raise
    finally:
        os.close(fd)


def make_dir(path: Path) -> None:
    """`mkdir -p path`; a failure is a `WriteError` naming `path`."""
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise write_error(path, e) from None
