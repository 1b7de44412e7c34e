"""Every navigation command that writes a run directory writes the one layout of
`reil.protocols.nav`, which `reil eval RUN_DIR` and `reil run --tasks ... --run-dir RUN_DIR`
read: `reil train nav-th` (online, `--resume`), `reil record nav-th`, `reil train --offline` on
its dataset, `reil teleop nav`. Tiny sizes (shared, so they compile once) and 8-step episodes."""
from __future__ import annotations

import json

import pytest

import reil  # noqa: F401
from reil.cli.main import main
from reil.data.rundir import RunDir

TINY = ["--preset", "cpu", "--latent", "8", "--tc-length", "4", "--tc-filters", "4", "--critic-hidden", "8",
        "--batch-size", "2", "--epochs-per-episode", "1", "--chunk-blocks", "1", "--set", "max_steps=8"]


def _read_by_eval_and_run(run_dir, capsys, task="th") -> None:
    capsys.readouterr()
    assert main(["eval", str(run_dir), "--episodes", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["task"] == f"nav-{task}" and out["episodes"] == 1 and 1 <= out["episode_length"] <= 8
    assert main(["run", "--tasks", f"{task},{task}", "--run-dir", str(run_dir)]) == 0
    rows = [json.loads(ln) for ln in capsys.readouterr().out.strip().splitlines()]
    assert [r["task"] for r in rows] == [task, task] and all(1 <= r["steps"] <= 8 for r in rows)


def test_reil_train_nav_writes_its_run_directory_resumes_it_and_eval_and_run_read_it(tmp_path, capsys, monkeypatch):
    from reil.protocols.nav import NavRun

    run = tmp_path / "train"
    save = NavRun.save

    def stop_after_first(self, *a, **kw):  # as Ctrl-C would, between two episodes
        save(self, *a, **kw)
        raise KeyboardInterrupt
    monkeypatch.setattr(NavRun, "save", stop_after_first)
    assert main(["train", "nav-th", "--run-dir", str(run), "--episodes", "2", *TINY]) == 130
    monkeypatch.setattr(NavRun, "save", save)
    assert len(RunDir.open(run).read_metrics()) == 1 and not (run / "summary.json").exists()
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    rd = RunDir.open(run)
    assert rd.run["nav"]["protocol"] == "online" and rd.run["nav"]["settings"]["latent"] == 8
    assert rd.run["nav"]["settings"]["max_steps"] == 8 and rd.run["config"]["batch_size"] == 2
    assert [m["episode"] for m in rd.read_metrics()] == [0, 1] and (run / "tb").is_dir()
    assert json.loads((run / "summary.json").read_text())["episodes"] == 2
    assert main(["train", "--resume", str(run), "--latent", "9"]) == 2
    assert "keeps the settings" in capsys.readouterr().err
    _read_by_eval_and_run(run, capsys)


def test_record_nav_then_train_offline_on_its_dataset_both_make_run_directories_eval_and_run_read(tmp_path, capsys):
    rec, ds, off = tmp_path / "rec", tmp_path / "ds", tmp_path / "off"
    assert main(["record", "nav-th", "--episodes", "1", "--dataset", str(ds), "--run-dir", str(rec), *TINY]) == 0
    assert RunDir.open(rec).run["nav"]["protocol"] == "record"
    _read_by_eval_and_run(rec, capsys)
    assert main(["train", "--offline", str(ds), "--run-dir", str(off), "--epochs", "1", "--no-progress", *TINY]) == 0
    assert RunDir.open(off).run["nav"]["protocol"] == "offline"
    _read_by_eval_and_run(off, capsys)
    assert main(["train", "--resume", str(off)]) == 2
    assert "not an online navigation run" in capsys.readouterr().err


def test_teleop_nav_run_directory_is_read_by_eval_and_run(tmp_path, capsys):
    pytest.importorskip("pygame")
    run = tmp_path / "teleop"
    assert main(["teleop", "nav", "--task", "th", "--episodes", "1", "--speed", "100", "--no-gamepad",
                 "--dataset", str(tmp_path / "ds"), "--run-dir", str(run), *TINY]) == 0
    assert RunDir.open(run).run["nav"]["protocol"] == "teleop"
    _read_by_eval_and_run(run, capsys)


def test_reil_run_without_a_run_dir_trains_here_on_expert_demonstrations_and_refuses_mixing_the_two(tmp_path, capsys):
    assert main(["run", "--tasks", "oa,th", "--train-episodes", "0", *TINY]) == 0
    rows = [json.loads(ln) for ln in capsys.readouterr().out.strip().splitlines()]
    assert [r["task"] for r in rows] == ["oa", "th"]
    assert main(["run", "--tasks", "oa", "--run-dir", str(tmp_path), "--train-episodes", "1"]) == 2
    assert "--run-dir runs that run's agent" in capsys.readouterr().err
    assert main(["train", "nav-oa", "--budget", "5", "--run-dir", str(tmp_path / "x")]) == 2
    assert "CartPole options" in capsys.readouterr().err and not (tmp_path / "x").exists()
    # the CartPole learner profile is not silently dropped from a navigation run
    assert main(["train", "nav-oa", "--profile", "authors", "--run-dir", str(tmp_path / "x")]) == 2
    assert "--profile: CartPole options" in capsys.readouterr().err and not (tmp_path / "x").exists()
