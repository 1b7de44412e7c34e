"""`reil bench cartpole` checkpoints every task after every chunk (`--out/checkpoints`), so an
interrupted algorithm continues from its last chunk with `--resume` and ends as if it had not
stopped: the same runs in results.json, bit for bit on one machine (learning on, so any state
the checkpoint lost would show)."""
import json

import pytest

from reil.bench import cartpole as bench
from reil.bench import report

from benchtables import table_args, table_runs

# seed 1 succeeds in the first chunk (37 steps) and leaves the batch after it; seed 0 learns on
# to step 181 (`test_vectorised_learner_equals_single_run_learner_and_finished_runs_stay_frozen`)
TABLE = ["--seeds", "2", "--algos", "reil", "--budget", "200", "--chunk", "50", "--success-len", "30", "--no-progress"]


def _args(out, *extra):
    return table_args(TABLE, out, *extra)


_runs = table_runs


class Stop(BaseException):
    """A stop from outside (Ctrl-C, a kill), after a checkpoint was written."""


def _stop_after(monkeypatch, *chunks):
    """The n-th `run_algo` call stops right after its `chunks[n]`-th checkpoint (None: runs to
    its end); returns how each call started (None: afresh, else the chunks of its checkpoint)."""
    real, calls = bench.run_algo, []

    def run_algo(algo, seeds, *a, on_checkpoint=None, resume=None, **k):
        limit = chunks[len(calls)]
        calls.append(None if resume is None else json.loads(bench.unpack(resume)[0])["chunks"])
        seen = []

        def checkpoint(data, status):
            on_checkpoint(data, status)
            seen.append(status)
            if len(seen) == limit:
                raise Stop

        return real(algo, seeds, *a, on_checkpoint=checkpoint, resume=resume, **k)

    monkeypatch.setattr(bench, "run_algo", run_algo)
    return calls


@pytest.mark.slow
def test_an_interrupted_algorithm_continues_from_its_last_chunk_as_if_it_had_not_stopped(tmp_path, monkeypatch,
                                                                                         capsys):
    whole = tmp_path / "whole"
    bench.run(_args(whole))
    assert [r["env_steps"] for r in _runs(whole)] == [181, 37], "setup changed"

    out = tmp_path / "out"
    ckpt = out / bench.CHECKPOINT_DIR / "reil-s0-1.msgpack"
    # stopped after chunk 1: seed 1 is over, still in the batch's state (it leaves the batch after)
    calls = _stop_after(monkeypatch, 1, 2, None)
    with pytest.raises(Stop):
        bench.run(_args(out))
    assert ckpt.exists() and not (out / report.RESULTS_FILE).exists()
    counters = json.loads(bench.unpack(ckpt.read_bytes())[0])
    assert counters["chunks"] == 1 and counters["batch"] == [0, 1] and counters["final"][1]["success"]
    # resumed, and stopped again after two more chunks: by then seed 1 has left the batch
    with pytest.raises(Stop):
        bench.run(_args(out, "--resume"))
    counters = json.loads(bench.unpack(ckpt.read_bytes())[0])
    assert counters["chunks"] == 3 and counters["batch"] == [0]
    assert "--resume continues reil-s0-1 after its chunk 1" in capsys.readouterr().err
    bench.run(_args(out, "--resume"))
    assert calls == [None, 1, 3]
    assert _runs(out) == _runs(whole)
    res = json.loads((out / report.RESULTS_FILE).read_text())
    assert res["meta"]["complete"] and res["meta"]["per_algo"]["reil"]["config"] == \
        json.loads((whole / report.RESULTS_FILE).read_text())["meta"]["per_algo"]["reil"]["config"]
    assert not (out / bench.CHECKPOINT_DIR).exists()  # the finished algorithm's checkpoints are gone


def test_a_checkpoint_made_with_other_settings_is_not_continued(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    _stop_after(monkeypatch, 1)
    with pytest.raises(Stop):
        bench.run(_args(out, "--set", "updates_per_step=0"))
    path = out / bench.CHECKPOINT_DIR
    key = json.loads(bench.unpack((path / "reil-s0-1.msgpack").read_bytes())[0])["key"]
    settings = {k: v for k, v in key.items() if k not in ("seeds", "chunk", "config")}
    task = bench.Task("reil", (0, 1))
    assert bench._Checkpoints(path, settings, 50, {"updates_per_step": 0}).load([task]) == ({}, {task: (
        path / "reil-s0-1.msgpack").read_bytes()})
    assert bench._Checkpoints(path, settings, 50, {}).load([task]) == ({}, {})
    assert bench._Checkpoints(path, settings, 40, {"updates_per_step": 0}).load([task]) == ({}, {})
    err = capsys.readouterr().err
    assert "--resume starts reil-s0-1 over: config differ" in err and "chunk differ" in err
    (path / "reil-s0-1.msgpack").write_bytes(b"not a checkpoint")  # damaged: start over, one line
    assert bench._Checkpoints(path, settings, 50, {"updates_per_step": 0}).load([task]) == ({}, {})
    assert "its checkpoint does not load" in capsys.readouterr().err


def test_a_checkpoint_from_before_a_config_field_existed_still_resumes(tmp_path):
    """A task's checkpoint records its resolved config; one written before a field was added
    ran with that field's default, so it matches (as results.json does), and a real change does not."""
    from reil.bench.cartpole import Task, _Checkpoints

    settings = {"budget": 200, "profile": "paper"}
    store = _Checkpoints(tmp_path, settings, 50, {})
    task = Task("reil", (0, 1))
    theirs = store.key(task)
    assert store._differ(theirs, task) == []
    older = {**theirs, "config": {k: v for k, v in theirs["config"].items() if k != "ask_cut"}}
    assert store._differ(older, task) == []
    changed = {**theirs, "config": {**theirs["config"], "beta": 0.3}}
    assert store._differ(changed, task) == ["config"]
