"""Bad input at the command line: one clear line on stderr, non-zero exit, no traceback,
nothing overwritten."""
import json
import subprocess
import sys

import pytest


def reil(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "reil", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def assert_one_line_error(r, *needles):
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0]


@pytest.mark.parametrize("args,needle", [
    (("train", "cartpole", "--algo", "dagger"), "unknown algorithm"),
    (("train", "pendulum"), "unknown environment"),
    (("train", "cartpole", "--set", "gamma=1.5"), "gamma"),
    (("train", "cartpole", "--set", "batch_size=0"), "batch_size"),
    (("train", "cartpole", "--set", "r_int=500"), "r_int"),
    (("train", "cartpole", "--set", "nonsense=1"), "unknown config field"),
    (("train", "cartpole", "--budget", "0"), "budget"),
    (("train", "cartpole", "--handback", "0"), "hand-back scale"),
    (("train", "cartpole", "--expert", "/nonexistent/expert.msgpack"), "no expert checkpoint"),
])
def test_bad_train_input_is_one_line_error(tmp_path, args, needle):
    r = reil(*args, "--run-dir", str(tmp_path / "run"))
    assert_one_line_error(r, needle)
    assert not (tmp_path / "run").exists(), "nothing may be written on bad input"


@pytest.mark.parametrize("args,needle", [
    (("cartpole", "--algos", "dagger"), "unknown algorithm"),
    (("cartpole", "--seeds", "0"), "--seeds"),
    (("cartpole", "--set", "gamma=1.5"), "gamma"),
    (("nav", "--task", "oa", "--algos", "dagger"), "dagger"),
    (("nav", "--task", "oa", "--jobs", "0"), "--jobs must be >= 1"),
    (("nav", "--task", "oa", "--mode", "offline", "--jobs", "2"), "online runs side by side"),
])
def test_bad_bench_input_is_one_line_error(tmp_path, args, needle):
    r = reil("bench", *args, "--out", str(tmp_path / "out"))
    assert_one_line_error(r, needle)
    assert not (tmp_path / "out").exists(), "nothing may be written on bad input"


@pytest.mark.parametrize("argv,table", [((), "reil.cli.main:COMMANDS"), (("bench",), "reil.cli.bench:BENCHES")])
def test_every_command_is_in_the_help(argv, table):
    # a command whose module fails to import must fail the CLI, never drop out of its help
    import importlib

    module, name = table.split(":")
    r = reil(*argv, "--help")
    assert r.returncode == 0, r.stderr
    listed = {ln.split()[0] for ln in r.stdout.splitlines() if ln.startswith("    ") and ln.strip()}
    missing = sorted(set(getattr(importlib.import_module(module), name)) - listed)
    assert not missing, f"not in `reil {' '.join(argv)} --help`: {missing}\n{r.stdout}"


def test_missing_run_dir_is_one_line_error(tmp_path):
    assert_one_line_error(reil("eval", str(tmp_path / "nope")), "not found")
    assert_one_line_error(reil("train", "--resume", str(tmp_path / "nope")), "not found")
    assert_one_line_error(reil("train", "--resume", str(tmp_path / "nope"), "--d-good", "paper"), "for new runs")


def test_foreign_directory_is_one_line_error(tmp_path):
    (tmp_path / "x.txt").write_text("hi")
    assert_one_line_error(reil("eval", str(tmp_path)), "not a reil run directory")


def test_corrupt_checkpoint_is_one_line_error_and_left_alone(tmp_path):
    run = tmp_path / "run"
    r = reil("train", "cartpole", "--run-dir", str(run), "--budget", "60", "--set", "updates_per_step=1", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "environment steps 60" in r.stdout
    ck = run / "checkpoint.msgpack"
    ck.write_bytes(b"garbage" * 10)
    assert_one_line_error(reil("eval", str(run)), "corrupt checkpoint")
    assert_one_line_error(reil("train", "--resume", str(run)), "corrupt checkpoint")
    assert ck.read_bytes() == b"garbage" * 10


def test_existing_run_dir_is_not_overwritten(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "keep.txt").write_text("precious")
    assert_one_line_error(reil("train", "cartpole", "--run-dir", str(run)), "already exists")
    assert (run / "keep.txt").read_text() == "precious"


def test_eval_reports_lengths_and_failures(tmp_path):
    run = tmp_path / "run"
    assert reil("train", "cartpole", "--run-dir", str(run), "--budget", "50", "--set", "updates_per_step=1",
                "--no-progress").returncode == 0
    r = reil("eval", str(run), "--episodes", "3")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert len(out["episode_lengths"]) == 3 and 0 <= out["failures"] <= 3
    assert_one_line_error(reil("eval", str(run), "--episodes", "0"), "episodes")


def test_bench_throughput_prints_the_documented_figures():
    # a schema check on a tiny run, not a timing test: the keys the README's speed table cites
    r = reil("bench", "throughput", "--updates", "100", "--loop-steps", "30", "--repeats", "2", "--no-reference")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    for k in ("learner_updates_per_s", "loop_env_steps_per_s", "learner_us_per_update"):
        assert out[k] > 0
    assert len(out["repeats"]) == 2 and out["reference"] == "skipped"
    assert out["machine"]["cpu"].strip() and out["machine"]["load_average_1min"] >= 0  # what the figures came from
    best = max(max(rep["unpinned"]["learner_updates_per_s"], rep["pinned_one_core"]["learner_updates_per_s"])
               for rep in out["repeats"])
    assert out["learner_updates_per_s"] == best
    assert_one_line_error(reil("bench", "throughput", "--repeats", "0"), "--repeats")


@pytest.mark.parametrize("args,needle", [
    (("--noise", "-0.1"), "--noise must be >= 0"),
    (("--noise", "1.5", "--noise-form", "mixture"), "weight in [0, 1]"),
    (("--trials", "0"), "--trials"),
])
def test_bad_expert_check_input_is_one_line_error(args, needle):
    assert_one_line_error(reil("expert", "check", "cartpole", *args), needle)


@pytest.mark.parametrize("args,needle", [
    (("--set", "nonsense=1"), "unknown config field"),
    (("--set", "gamma=1.5"), "gamma"),
    (("--set", "actor_lr"), "key=value"),
    (("--max-steps", "0"), "--max-steps"),
    (("--upright-target", "0"), "upright target"),
    (("--upright-target", "nan"), "upright target"),
])
def test_bad_expert_train_input_is_one_line_error(tmp_path, args, needle):
    out = tmp_path / "e.msgpack"
    assert_one_line_error(reil("expert", "train", "cartpole", "--out", str(out), *args), needle)
    assert not out.exists() and not out.with_suffix(".json").exists(), "nothing may be written on bad input"


@pytest.mark.parametrize("record,needle", [("[1, 2]", "got a list"), ("{}", "no task, algo, seed, config"),
                                           ('{"task": "cartpole", "seed": 0}', "no algo, config"),
                                           ('{"task": "cartpole", "algo": "reil", "seed": "0", "config": {}}',
                                            "seed is a str")])
def test_a_run_json_that_is_not_a_run_record_is_one_line_on_resume_and_eval(tmp_path, record, needle):
    (tmp_path / "run.json").write_text(record)
    for args in (("train", "--resume", str(tmp_path)), ("eval", str(tmp_path))):
        r = reil(*args)
        assert r.returncode == 2
        assert_one_line_error(r, needle)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]


@pytest.mark.parametrize("sidecar", ["{}", '{"act_dim": 1}'])
def test_an_expert_whose_sidecar_describes_no_actor_is_one_line_and_writes_nothing(tmp_path, sidecar):
    import shutil

    from reil.supervisors.cartpole import expert_path

    shutil.copy(expert_path(), tmp_path / "e.msgpack")
    (tmp_path / "e.json").write_text(sidecar)
    r = reil("train", "cartpole", "--expert", str(tmp_path / "e.msgpack"), "--run-dir", str(tmp_path / "run"))
    assert_one_line_error(r, "policy metadata")
    assert not (tmp_path / "run").exists()
