"""Faults while writing: a full disk or a read-only output is one line and an exit code with the
previous files intact and no temporary file left; a damaged metrics row is named, not silently
cut; a run killed at any point (before its first checkpoint, between a dataset append and the
checkpoint, during a checkpoint write) resumes to the same metrics rows, TensorBoard scalars and
dataset episodes as a run that was never interrupted, each episode once."""
from __future__ import annotations

import errno
import json
import re
import struct

import h5py
import numpy as np
import pytest

from reil.cli.main import main
from reil.data import atomic
from reil.data.rundir import RunDir, RunDirError

RECORD = ["--set", "updates_per_step=1", "--max-steps", "30", "--seed", "2"]
EPISODES = 3


class Killed(BaseException):
    """A `kill -9` at an injected point: nothing of the process's own cleanup can catch it."""


# ----------------------------------------------------------------------------- readers
def tb_scalars(run_dir) -> list[tuple[str, int, float]]:
    """Every scalar in `run_dir/tb`, read with TensorBoard's record framing and tensorboardX's
    protobufs (not `reil.data.events`, the writer under test)."""
    from tensorboardX.proto.event_pb2 import Event
    from tensorboardX.record_writer import masked_crc32c

    out = []
    for p in sorted((run_dir / "tb").glob("events.out.tfevents.*")):
        raw, pos = p.read_bytes(), 0
        while pos < len(raw):
            (n,) = struct.unpack("<Q", raw[pos:pos + 8])
            assert struct.unpack("<I", raw[pos + 8:pos + 12])[0] == masked_crc32c(raw[pos:pos + 8])
            data = raw[pos + 12:pos + 12 + n]
            assert struct.unpack("<I", raw[pos + 12 + n:pos + 16 + n])[0] == masked_crc32c(data), f"{p} is damaged"
            ev = Event.FromString(data)
            out += [(v.tag, int(ev.step), float(v.simple_value)) for v in ev.summary.value]
            pos += 16 + n
    return out


def scalars_once(run_dir) -> dict:
    s = tb_scalars(run_dir)
    keys = [(tag, step) for tag, step, _ in s]
    assert len(keys) == len(set(keys)), "a TensorBoard scalar is in the run directory twice"
    return {(tag, step): v for tag, step, v in s if tag != "charts/SPS"}  # a wall-clock rate, as rows drop wall_time_s


def rows(run_dir) -> list[dict]:
    return [{k: v for k, v in r.items() if "wall" not in k} for r in RunDir.open(run_dir).read_metrics()]


def episodes(ds) -> list[dict]:
    with h5py.File(ds / "data" / "main_data.hdf5", "r") as f:
        n = len([k for k in f if k.startswith("episode_")])
        return [{"seed": int(f[f"episode_{i}"].attrs["seed"]),
                 **{k: np.asarray(f[f"episode_{i}/{k}"]) for k in ("observations", "actions", "truncations", "terminations")}}
                for i in range(n)]


def same_episodes(a, b) -> None:
    assert [e["seed"] for e in a] == [e["seed"] for e in b]
    for x, y in zip(a, b):
        for k in ("observations", "actions", "truncations", "terminations"):
            np.testing.assert_array_equal(x[k], y[k])


def no_tmp_files(*dirs) -> None:
    left = [p for d in dirs for p in d.rglob("*.tmp")]
    assert not left, f"temporary files left behind: {left}"


def record(tmp_path, name, episodes=EPISODES) -> int:
    return main(["record", "cartpole", "--episodes", str(episodes), "--dataset", str(tmp_path / f"{name}-ds"),
                 "--run-dir", str(tmp_path / f"{name}-run"), *RECORD])


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """`reil record cartpole` of 3 episodes in one go: what every interrupted one must end as."""
    tmp = tmp_path_factory.mktemp("full")
    assert record(tmp, "full") == 0
    return {"rows": rows(tmp / "full-run"), "scalars": scalars_once(tmp / "full-run"),
            "episodes": episodes(tmp / "full-ds")}


def test_episodes_cut_by_max_steps_are_truncated_at_their_last_step(uninterrupted):
    eps = uninterrupted["episodes"]
    assert len(eps) == EPISODES
    cut = [e for e in eps if len(e["actions"]) == 30 and not e["terminations"][-1]]
    assert cut, "setup changed: no episode reached --max-steps"
    for e in cut:
        assert e["truncations"][-1] and not e["truncations"][:-1].any()


# ----------------------------------------------------------------------------- kills
def _kill_at_checkpoint(monkeypatch, n: int, *, mid_write: bool = False):
    """Kill the process at its `n`-th checkpoint (1: the session's start, which records the
    dataset's episode count; 2: after episode 0): before it (the episode is in the dataset, the
    metrics and TensorBoard, not in the checkpoint), or half-way through writing it."""
    calls = {"n": 0}
    save = RunDir.save_checkpoint

    def killed_save(self, tree, counters):
        calls["n"] += 1
        if calls["n"] != n:
            return save(self, tree, counters)
        if not mid_write:
            raise Killed
        write = atomic._write_fd

        def half(fd, data):
            write(fd, data[:len(data) // 2])
            raise Killed

        monkeypatch.setattr(atomic, "_write_fd", half)
        try:
            save(self, tree, counters)
        finally:
            monkeypatch.setattr(atomic, "_write_fd", write)
    monkeypatch.setattr(RunDir, "save_checkpoint", killed_save)


@pytest.mark.parametrize("point,n,mid_write", [
    ("before the first checkpoint", 2, False),
    ("between a dataset append and its checkpoint", 3, False),
    ("during a checkpoint write", 4, True),
], ids=["before-first-checkpoint", "after-append-before-checkpoint", "during-checkpoint-write"])
def test_record_killed_then_resumed_holds_every_episode_once(tmp_path, monkeypatch, uninterrupted, point, n, mid_write):
    _kill_at_checkpoint(monkeypatch, n, mid_write=mid_write)
    with pytest.raises(Killed):
        record(tmp_path, "cut")
    monkeypatch.undo()
    run, ds = tmp_path / "cut-run", tmp_path / "cut-ds"
    assert len(episodes(ds)) == n - 1  # the episode of the lost checkpoint is in the dataset already
    if mid_write:  # what a real kill leaves: the half-written replacement beside the last good file
        (run / "checkpoint.msgpack.tmp").write_bytes(b"\x00" * 100)
    done = RunDir.open(run).load_counters().get("episodes", 0)
    assert record(tmp_path, "cut", episodes=EPISODES - done) == 0
    assert rows(run) == uninterrupted["rows"]
    assert scalars_once(run) == uninterrupted["scalars"]
    same_episodes(episodes(ds), uninterrupted["episodes"])
    no_tmp_files(run, ds)


KILL_SCRIPT = """
import os, signal, sys
from reil.cli.main import main
from reil.data import atomic
from reil.data.rundir import RunDir

calls, save, write = [0], RunDir.save_checkpoint, atomic._write_fd

def half_then_kill(fd, data):
    write(fd, data[:len(data) // 2])
    os.kill(os.getpid(), signal.SIGKILL)

def save_killed_at(self, tree, counters):
    calls[0] += 1
    if calls[0] == int(sys.argv[1]):
        atomic._write_fd = half_then_kill
    save(self, tree, counters)

RunDir.save_checkpoint = save_killed_at
main(sys.argv[2:])
"""


def test_record_sigkilled_during_a_checkpoint_write_resumes_to_every_episode_once(tmp_path, uninterrupted):
    """A real `kill -9` (no cleanup of the process runs) half-way through the third checkpoint:
    the half-written temporary file stays beside the last good checkpoint, the episode is in the
    dataset, the metrics and TensorBoard but not in the checkpoint."""
    import signal
    import subprocess
    import sys

    run, ds = tmp_path / "cut-run", tmp_path / "cut-ds"
    args = ["record", "cartpole", "--episodes", str(EPISODES), "--dataset", str(ds), "--run-dir", str(run), *RECORD]
    r = subprocess.run([sys.executable, "-c", KILL_SCRIPT, "3", *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    assert (run / "checkpoint.msgpack.tmp").exists() and len(episodes(ds)) == 2
    assert len(RunDir.open(run).read_metrics()) == 2 and RunDir.open(run).load_counters()["episodes"] == 1
    assert record(tmp_path, "cut", episodes=EPISODES - 1) == 0
    assert rows(run) == uninterrupted["rows"]
    assert scalars_once(run) == uninterrupted["scalars"]
    same_episodes(episodes(ds), uninterrupted["episodes"])
    no_tmp_files(run, ds)


def test_a_dataset_episode_the_run_did_not_record_is_never_removed(tmp_path, monkeypatch, uninterrupted):
    _kill_at_checkpoint(monkeypatch, 3)
    with pytest.raises(Killed):
        record(tmp_path, "cut")
    monkeypatch.undo()
    # another recording appended to the same dataset meanwhile: two episodes beyond the checkpoint
    assert main(["record", "cartpole", "--episodes", "1", "--dataset", str(tmp_path / "cut-ds"), "--no-learn",
                 "--max-steps", "5"]) == 0
    before = (tmp_path / "cut-ds" / "data" / "main_data.hdf5").read_bytes()
    assert record(tmp_path, "cut", episodes=1) == 2
    assert (tmp_path / "cut-ds" / "data" / "main_data.hdf5").read_bytes() == before


def test_train_cartpole_killed_then_resumed_matches_the_uninterrupted_run(tmp_path, monkeypatch):
    """The CartPole engine (a checkpoint per chunk): killed before its first checkpoint (the
    chunk's rows and scalars are written), and during the second checkpoint's write."""
    from reil.interaction.train import new_run
    from reil.protocols.cartpole import train_run

    fast, budget, chunk = {"updates_per_step": 1}, 300, 100
    full = new_run("cartpole", "reil", 4, tmp_path / "full", fast, budget=budget)
    train_run(full, progress=False, chunk=chunk)
    want_rows, want_scalars = rows(full.path), scalars_once(full.path)
    assert len(want_rows) > 3
    for name, n, mid in (("first", 1, False), ("write", 2, True)):
        rd = new_run("cartpole", "reil", 4, tmp_path / name, fast, budget=budget)
        _kill_at_checkpoint(monkeypatch, n, mid_write=mid)
        with pytest.raises(Killed):
            train_run(rd, progress=False, chunk=chunk)
        monkeypatch.undo()
        assert len(rows(rd.path)) > RunDir.open(rd.path).load_counters().get("episodes", 0)  # rows beyond it
        train_run(RunDir.open(rd.path), progress=False, chunk=chunk)
        assert rows(rd.path) == want_rows, name
        assert scalars_once(rd.path) == want_scalars, name
        no_tmp_files(rd.path)


# ----------------------------------------------------------------------------- a full or read-only disk
def _fail_writes(monkeypatch, code: int, under):
    """Every output file below `under` cannot be opened (EROFS), or every write fails (ENOSPC)."""
    write, open_ = atomic._write_fd, atomic._open
    under = str(under)

    def failing_open(path, flags):
        if str(path).startswith(under) and code == errno.EROFS:
            raise OSError(code, "Read-only file system", str(path))
        return open_(path, flags)

    def failing_write(fd, data):
        if code == errno.ENOSPC:
            write(fd, data[:len(data) // 3])  # the disk fills up part-way through
            raise OSError(code, "No space left on device")
        return write(fd, data)

    monkeypatch.setattr(atomic, "_open", failing_open)
    monkeypatch.setattr(atomic, "_write_fd", failing_write)


def _one_line(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    return err[0]


def test_a_full_disk_is_one_line_exit_1_and_the_run_continues_once_there_is_room(tmp_path, monkeypatch, capsys,
                                                                                  uninterrupted):
    run, ds = tmp_path / "cut-run", tmp_path / "cut-ds"
    assert record(tmp_path, "cut", episodes=1) == 0
    good = {p: p.read_bytes() for p in (run / "checkpoint.msgpack", run / "metrics.jsonl", run / "run.json")}
    capsys.readouterr()
    # h5py's own writes get through: the episode's HDF5 file is replaced, its metadata.json is not
    _fail_writes(monkeypatch, errno.ENOSPC, tmp_path)
    assert record(tmp_path, "cut", episodes=2) == 1
    assert _one_line(capsys) == f"reil record: error: cannot write {ds / 'data' / 'metadata.json'}: No space left on device"
    monkeypatch.undo()
    for p, data in good.items():
        assert p.read_bytes() == data, p
    no_tmp_files(run, ds)
    assert len(episodes(ds)) == 2 and json.loads((ds / "data" / "metadata.json").read_text())["total_episodes"] == 1
    # once there is room again, the run continues as if nothing had happened
    assert record(tmp_path, "cut", episodes=EPISODES - 1) == 0
    assert rows(run) == uninterrupted["rows"]
    assert scalars_once(run) == uninterrupted["scalars"]
    same_episodes(episodes(ds), uninterrupted["episodes"])


def test_a_full_disk_during_the_checkpoint_keeps_the_previous_one(tmp_path, monkeypatch, capsys):
    run = tmp_path / "cut-run"
    assert record(tmp_path, "cut", episodes=1) == 0
    good = (run / "checkpoint.msgpack").read_bytes()
    capsys.readouterr()
    write, save = atomic._write_fd, RunDir.save_checkpoint

    def fail(fd, data):
        write(fd, data[:1000])
        raise OSError(errno.ENOSPC, "No space left on device")

    def full_at_checkpoint(self, tree, counters):
        monkeypatch.setattr(atomic, "_write_fd", fail)
        try:
            save(self, tree, counters)
        finally:
            monkeypatch.setattr(atomic, "_write_fd", write)

    monkeypatch.setattr(RunDir, "save_checkpoint", full_at_checkpoint)
    assert record(tmp_path, "cut", episodes=1) == 1
    assert _one_line(capsys) == f"reil record: error: cannot write {run / 'checkpoint.msgpack'}: No space left on device"
    monkeypatch.undo()
    assert (run / "checkpoint.msgpack").read_bytes() == good
    no_tmp_files(tmp_path)


def test_a_read_only_output_is_one_line_exit_1_with_nothing_changed(tmp_path, monkeypatch, capsys):
    ds = tmp_path / "ro-ds"
    assert main(["record", "cartpole", "--episodes", "1", "--dataset", str(ds), "--no-learn", "--max-steps", "5"]) == 0
    before = {p: p.read_bytes() for p in (ds / "data").iterdir()}
    capsys.readouterr()
    _fail_writes(monkeypatch, errno.EROFS, ds)
    assert main(["record", "cartpole", "--episodes", "1", "--dataset", str(ds), "--no-learn", "--max-steps", "5"]) == 1
    line = _one_line(capsys)
    assert line == f"reil record: error: cannot write {ds / 'data' / 'main_data.hdf5'}: Read-only file system"
    monkeypatch.undo()
    assert {p: p.read_bytes() for p in (ds / "data").iterdir()} == before
    no_tmp_files(ds)


def test_a_write_error_in_the_atomic_writer_removes_its_temporary_file(tmp_path, monkeypatch):
    target = tmp_path / "f.json"
    atomic.atomic_write(target, b"old")
    monkeypatch.setattr(atomic, "_write_fd", lambda fd, data: (atomic.os.write(fd, data[:2]), _raise(errno.ENOSPC)))
    with pytest.raises(atomic.WriteError, match=re.escape(f"cannot write {target}: No space left on device")):
        atomic.atomic_write(target, b"new content")
    assert target.read_bytes() == b"old" and not list(tmp_path.glob("*.tmp"))
    (tmp_path / "m.jsonl").write_text('{"a": 1}\n')
    with pytest.raises(atomic.WriteError):
        atomic.append_line(tmp_path / "m.jsonl", json.dumps({"a": 2}))
    assert (tmp_path / "m.jsonl").read_text() == '{"a": 1}\n'  # no half line


def _raise(code):
    raise OSError(code, "No space left on device")


# ----------------------------------------------------------------------------- damaged metrics
def _metrics_run(tmp_path) -> RunDir:
    rd = RunDir.create(tmp_path / "m", {"seed": 0})
    for i in range(4):
        rd.append_metrics({"episode": i})
    return rd


def test_a_partial_last_metrics_line_is_tolerated_and_dropped_on_resume(tmp_path):
    rd = _metrics_run(tmp_path)
    with open(rd.path / "metrics.jsonl", "a") as f:
        f.write('{"episode": 4, "len')  # a kill during the append
    assert [r["episode"] for r in rd.read_metrics()] == [0, 1, 2, 3]
    rd.reconcile({"episodes": 4, "env_steps": 0})
    assert (rd.path / "metrics.jsonl").read_text().count("\n") == 4
    rd.append_metrics({"episode": 4})
    assert [r["episode"] for r in rd.read_metrics()] == [0, 1, 2, 3, 4]


def test_a_damaged_metrics_line_in_the_middle_is_an_error_naming_it(tmp_path, capsys):
    rd = _metrics_run(tmp_path)
    lines = (rd.path / "metrics.jsonl").read_text().splitlines()
    lines[1] = lines[1][:5] + "\x00garbage"
    (rd.path / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(RunDirError, match="metrics.jsonl line 2: damaged row"):
        rd.read_metrics()
    with pytest.raises(RunDirError, match="line 2"):
        rd.reconcile({"episodes": 1, "env_steps": 0})
    assert (rd.path / "metrics.jsonl").read_text().splitlines() == lines  # nothing deleted

    # at the command line: one line, exit 2, and the run (here a recording) left as it was
    assert record(tmp_path, "r", episodes=2) == 0
    m = tmp_path / "r-run" / "metrics.jsonl"
    text = m.read_text().splitlines()
    text[0] = text[0][:-3]
    m.write_text("\n".join(text) + "\n")
    capsys.readouterr()
    assert record(tmp_path, "r", episodes=1) == 2
    assert f"{m} line 1: damaged row" in _one_line(capsys)
    assert m.read_text().splitlines() == text


def test_record_with_a_bad_dataset_leaves_no_run_directory(tmp_path, capsys):
    bad = tmp_path / "bad" / "data"
    bad.mkdir(parents=True)
    (bad / "metadata.json").write_text("{not json")
    assert main(["record", "cartpole", "--episodes", "1", "--dataset", str(tmp_path / "bad"),
                 "--run-dir", str(tmp_path / "run"), *RECORD]) == 2
    assert "corrupt dataset metadata" in _one_line(capsys)
    assert not (tmp_path / "run").exists()
    # nor the folders above it that it made (a first run's `runs/`)
    assert main(["record", "cartpole", "--episodes", "1", "--dataset", str(tmp_path / "bad"),
                 "--run-dir", str(tmp_path / "runs" / "deep" / "run"), *RECORD]) == 2
    assert not (tmp_path / "runs").exists()
