"""`reil bench cartpole --ray` / `--jobs N`: the tasks (an algorithm x seeds each) as Ray tasks
on a local Ray of two workers give the table of one process, bit for bit (learning on, so any
difference in what a task is given would show); a task that fails costs no other its runs; an
interrupted Ray table resumes from the checkpoints its tasks sent to the driver."""
import json

import pytest

from reil.bench import cartpole as bench
from reil.bench import report

from benchtables import table_args, table_runs

try:
    import ray
except ImportError:  # the test of the one-line error runs without it
    ray = None

TABLE = ["--seeds", "2", "--algos", "reil,hg-dagger", "--budget", "200", "--chunk", "100", "--success-len", "30",
         "--no-progress"]


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray of two workers for the module (its start costs seconds); `run_tasks` uses
    a Ray this process has started as it is."""
    import logging
    import warnings

    if ray is None:
        pytest.skip("ray is not installed")
    with warnings.catch_warnings():  # Ray starts its processes with fork + exec (reil.bench.parallel)
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("one")
    bench.run(_args(out))
    return _runs(out)


def test_without_ray_the_parallel_options_are_one_line_naming_the_extra(tmp_path):
    import subprocess
    import sys

    # `import ray` fails as it does where Ray is not installed
    code = ("import sys; sys.modules['ray'] = None; from reil.cli.main import main; "
            "sys.exit(main(sys.argv[1:]))")
    for argv in (["cartpole", "--jobs", "2"], ["nav", "--ray", "HOST:6379"]):
        r = subprocess.run([sys.executable, "-c", code, "bench", *argv, "--out", str(tmp_path / "out")],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert "pip install 'reil[ray]'" in r.stderr
    assert not (tmp_path / "out").exists()


def _args(out, *extra):
    return table_args(TABLE, out, *extra)


_runs = table_runs


@pytest.mark.slow
def test_a_ray_table_interrupted_and_resumed_is_the_table_of_one_process(local_ray, one_process, tmp_path, monkeypatch,
                                                                         capsys):
    # one Ray table, not two (an uninterrupted one as well): each costs a minute of the suite,
    # and the resumed table is compared with the one-process table run for run all the same
    assert [r["algo"] for r in one_process] == ["reil"] * 2 + ["hg-dagger"] * 2  # --algos order, not finish order
    assert any(r["supervised_steps"] for r in one_process) and any(r["success"] for r in one_process), "setup changed"
    out = tmp_path / "ray"
    real = bench._Checkpoints.sink

    def sink(self, progress):  # Ctrl-C in the driver once the third checkpoint is written
        write, seen = real(self, progress), []

        def on_message(name, data, status):
            write(name, data, status)
            seen.append(name)
            if len(seen) == 3:
                raise KeyboardInterrupt
        return on_message

    monkeypatch.setattr(bench._Checkpoints, "sink", sink)
    with pytest.raises(KeyboardInterrupt):
        bench.run(_args(out, "--jobs", "2"))
    left = sorted(p.name for p in (out / bench.CHECKPOINT_DIR).iterdir())
    assert any(n.endswith(".msgpack") for n in left), left
    monkeypatch.undo()
    bench.run(_args(out, "--jobs", "2", "--resume"))
    err = capsys.readouterr().err
    assert "--resume continues" in err or "--resume keeps the finished task" in err
    assert _runs(out) == one_process
    assert not (out / bench.CHECKPOINT_DIR).exists()
    meta = json.loads((out / report.RESULTS_FILE).read_text())["meta"]
    assert (meta["jobs"], meta["seeds_per_task"], meta["complete"]) == (2, 1, True)
    assert [meta["per_algo"][a]["tasks"] for a in ("reil", "hg-dagger")] == [2, 2]  # one seed per task
    assert meta["core_time_s"] == pytest.approx(sum(v["wall_s"] for v in meta["per_algo"].values()))


def _task(item, report):
    """A task for `run_tasks`: reports twice, fails on a negative item."""
    report("start", item)
    if item < 0:
        raise ValueError(f"item {item}")
    report("end", item)
    return 2 * item


def test_run_tasks_delivers_every_message_before_its_result_and_a_failure_costs_no_other(local_ray):
    import sys

    from reil.bench.parallel import run_tasks

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    messages, results = [], {}
    for item, res in run_tasks(_task, [1, -1, 3], on_message=lambda *m: messages.append(m)):
        assert ("start", item) in messages and (("end", item) in messages) == (item >= 0)
        results[item] = res
    assert results[1] == 2 and results[3] == 6
    assert isinstance(results[-1], ValueError) and str(results[-1]) == "item -1"  # the task's own exception
    assert sorted(messages) == sorted([("start", 1), ("end", 1), ("start", -1), ("start", 3), ("end", 3)])
