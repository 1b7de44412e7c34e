"""Configuration values are typed by their fields (`reil.algorithms.fields`) and checked before
anything is written: a bad `--set`, `--config`, seed, budget or expert is one line on stderr,
exit status 2, no traceback, and no file created; good values mean what they say."""
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reil.algorithms.config import ReILConfig, make_config

ENV = {"SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy", "MUJOCO_GL": "egl"}
EXPERT = Path(__file__).resolve().parents[1] / "reil" / "supervisors" / "experts" / "cartpole_td3"


def reil(*args, cwd):
    import os

    # datasets too go under cwd, so that "nothing created" covers them
    return subprocess.run([sys.executable, "-m", "reil", *args], capture_output=True, text=True, timeout=300,
                          cwd=cwd, env={**os.environ, **ENV, "MINARI_DATASETS_PATH": str(Path(cwd) / "datasets")})


def listing(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def assert_refused(r, needle):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0], lines[0]


@pytest.fixture
def files(tmp_path):
    """Inputs that live outside the watched working directory."""
    d = tmp_path / "inputs"
    d.mkdir()
    (d / "garbage.msgpack").write_bytes(b"not a policy" * 10)
    shutil.copy(EXPERT.with_suffix(".json"), d / "garbage.json")
    meta = json.loads(EXPERT.with_suffix(".json").read_text())
    shutil.copy(EXPERT.with_suffix(".msgpack"), d / "other-shape.msgpack")
    (d / "other-shape.json").write_text(json.dumps({**meta, "hidden": [7]}))
    (d / "bad-value.yaml").write_text("gamma: 1.5\n")
    (d / "bad-type.json").write_text(json.dumps({"batch_size": 12.5}))
    (d / "algo.yaml").write_text("algo: iarl\n")
    (d / "broken.yaml").write_text("beta: [0.1\n")
    (d / "list.json").write_text("[1, 2]")
    return d


BAD_TRAIN = [
    # ints refuse non-integers and text
    (("--set", "batch_size=3.5"), "batch_size must be an integer"),
    (("--set", "updates_per_step=xyz"), "updates_per_step must be an integer"),
    (("--set", "pretrain_updates=0.5"), "pretrain_updates must be an integer"),
    (("--set", "policy_delay=true"), "policy_delay must be an integer"),
    # floats refuse inf / nan and text
    (("--set", "critic_lr=nan"), "critic_lr must be a finite number"),
    (("--set", "alpha=-inf"), "alpha must be a finite number"),
    (("--set", "tau=Infinity"), "tau must be a finite number"),
    (("--set", "beta=lots"), "beta must be a number"),
    # booleans: true/false/True/False/1/0 only
    (("--set", "use_omega_int=yes"), "use_omega_int must be a boolean"),
    (("--set", "critic=off"), "critic must be a boolean"),
    (("--set", "bc=2"), "bc must be a boolean"),
    # tuples of ints, choices
    (("--set", "hidden=[32,7.5]"), "hidden must be a list of ints"),
    (("--set", "hidden=wide"), "hidden must be a list of ints"),
    (("--set", "squash=sigmoid"), "squash must be one of tanh, clip"),
    (("--set", "reward=sparse"), "reward must be one of"),
    # names
    (("--set", "algo=iarl"), "--algo"),
    (("--set", "betta=0.2"), "did you mean beta"),
    (("--set", "no_such_thing=1"), "valid: "),
    # memory: the replay memory's byte limit, and int32
    (("--set", "buffer_capacity=500000000"), "over the replay memory's limit"),
    (("--set", "buffer_capacity=99999999999"), "int32"),
    # ranges still checked after the types
    (("--set", "gamma=1.0"), "gamma must be in (0, 1)"),
    # options: the same rule in every command
    (("--seed", "-2"), "--seed must be >= 0"),
    (("--budget", "0"), "--budget must be >= 1"),
    (("--algo", "reil-pretrained", "--budget", "100"), "must exceed the demonstration steps"),
    (("--set", "epochs_per_episode=2"), "not part of the CartPole protocol"),
    # the expert is loaded and run before the run directory is made
    (("--expert", "{inputs}/garbage.msgpack"), "corrupt policy checkpoint"),
    (("--expert", "{inputs}/other-shape.msgpack"), "does not act on CartPole"),
    (("--expert", "{inputs}/nowhere.msgpack"), "no expert checkpoint"),
    # --config files
    (("--config", "{inputs}/bad-value.yaml"), "gamma must be in (0, 1)"),
    (("--config", "{inputs}/bad-type.json"), "batch_size must be an integer"),
    (("--config", "{inputs}/algo.yaml"), "--algo"),
    (("--config", "{inputs}/broken.yaml"), "not valid YAML"),
    (("--config", "{inputs}/list.json"), "expected a mapping"),
    (("--config", "{inputs}/missing.yaml"), "no such file"),
    # --set wins over --config, and is itself checked
    (("--config", "{inputs}/bad-value.yaml", "--set", "gamma=2"), "gamma must be in (0, 1), got 2.0"),
]


@pytest.mark.parametrize("args,needle", BAD_TRAIN, ids=[" ".join(a) for a, _ in BAD_TRAIN])
def test_bad_train_cartpole_input_is_refused_before_anything_is_written(tmp_path, files, args, needle):
    work = tmp_path / "work"
    work.mkdir()
    before = listing(work)
    args = [a.replace("{inputs}", str(files)) for a in args]
    assert_refused(reil("train", "cartpole", "--no-progress", *args, cwd=work), needle)
    assert listing(work) == before, "nothing may be created on bad input"


BAD_OTHER = [
    (("train", "--offline", "some-dataset", "--seed", "-3"), "--seed must be >= 0"),
    (("train", "nav-oa", "--set", "demo=sometimes"), "demo must be one of last-success, expert, none"),
    (("train", "nav-oa", "--set", "prev_action=maybe"), "prev_action must be a boolean"),
    (("train", "nav-oa", "--set", "latent=1.5"), "latent must be an integer"),
    (("train", "nav-oa", "--set", "alpha=inf"), "alpha must be a finite number"),
    (("train", "nav-oa", "--set", "algo=iarl"), "--algo"),
    (("train", "nav-oa", "--set", "latnet=8"), "did you mean latent"),
    (("train", "nav-oa", "--seed", "-1"), "--seed must be >= 0"),
    (("train", "nav-oa", "--episodes", "0"), "--episodes must be >= 1"),
    (("bench", "cartpole", "--set", "tau=inf", "--out", "out"), "tau must be a finite number"),
    (("bench", "cartpole", "--set", "bc=nope", "--out", "out"), "bc must be a boolean"),
    (("bench", "cartpole", "--config", "{inputs}/bad-type.json", "--out", "out"), "batch_size must be an integer"),
    (("bench", "cartpole", "--first-seed", "-1", "--out", "out"), "--first-seed must be >= 0"),
    (("bench", "cartpole", "--seeds", "2", "--set", "buffer_capacity=60000000", "--out", "out"),
     "GiB of replay memory"),
    (("bench", "nav", "--task", "oa", "--set", "tc_length=2.5", "--out", "out"), "tc_length must be an integer"),
    (("record", "cartpole", "--episodes", "1", "--dataset", "x", "--seed", "-1"), "--seed must be >= 0"),
    (("eval", "somewhere", "--seed", "-1"), "--seed must be >= 0"),
    (("teleop", "cartpole", "--no-gamepad", "--set", "bc=no"), "bc must be a boolean"),
    (("teleop", "nav", "--no-gamepad", "--set", "latent=2.5"), "latent must be an integer"),
    (("teleop", "nav", "--no-gamepad", "--algo", "dagger"), "unknown algorithm"),
    (("run", "--tasks", "oa", "--set", "demo=sometimes"), "demo must be one of"),
    (("expert", "train", "cartpole", "--out", "e.msgpack", "--set", "bc=maybe"), "bc must be a boolean"),
]


@pytest.mark.parametrize("args,needle", BAD_OTHER, ids=[" ".join(a) for a, _ in BAD_OTHER])
def test_bad_input_of_other_commands_is_refused_before_anything_is_written(tmp_path, files, args, needle):
    work = tmp_path / "work"
    work.mkdir()
    before = listing(work)
    args = [a.replace("{inputs}", str(files)) for a in args]
    assert_refused(reil(*args, cwd=work), needle)
    assert listing(work) == before, "nothing may be created on bad input"


# ------------------------------------------------------------------ the typed fields themselves
@pytest.mark.parametrize("text,want", [("true", True), ("True", True), ("1", True), (True, True), (1, True),
                                       ("false", False), ("False", False), ("0", False), (False, False), (0, False),
                                       (np.bool_(False), False)])
def test_booleans_accept_python_and_json_spellings(text, want):
    assert make_config("reil", "cartpole", bc=text, critic=True).bc is want


@pytest.mark.parametrize("bad", ["yes", "no", "on", "2", "", "none", 2, 0.5, None, [True]])
def test_booleans_refuse_everything_else(bad):
    with pytest.raises(ValueError, match="bc must be a boolean"):
        make_config("reil", "cartpole", bc=bad)


@pytest.mark.parametrize("value,want", [("32", 32), (32, 32), (32.0, 32), ("1e2", 100), (np.int64(8), 8)])
def test_ints_accept_integers_only(value, want):
    assert make_config("reil", "cartpole", batch_size=value).batch_size == want


@pytest.mark.parametrize("bad", [2.5, "2.5", "abc", True, "inf", math.nan, [3]])
def test_ints_refuse_the_rest(bad):
    with pytest.raises(ValueError, match="batch_size must be an integer"):
        make_config("reil", "cartpole", batch_size=bad)


@pytest.mark.parametrize("bad", ["inf", "-inf", "nan", math.inf, math.nan, True, "abc"])
@pytest.mark.parametrize("name", ["actor_lr", "alpha", "exploration_noise", "r_int"])
def test_floats_are_finite_numbers(name, bad):
    with pytest.raises(ValueError, match=f"{name} must be a"):
        make_config("reil", "cartpole", **{name: bad})


@pytest.mark.parametrize("value", ["[64,64]", "64,64", [64, 64], (64, 64), [64.0, 64]])
def test_hidden_is_a_tuple_of_ints(value):
    c = make_config("reil", "cartpole", hidden=value)
    assert c.hidden == (64, 64) and all(type(h) is int for h in c.hidden)
    assert ReILConfig.from_dict(json.loads(c.to_json())) == c


def test_text_overrides_are_typed_by_their_field():
    c = make_config("reil", "cartpole", bc="False", beta="0.25", updates_per_step="3", squash='"clip"')
    assert (c.bc, c.beta, c.updates_per_step, c.squash) == (False, 0.25, 3, "clip")
    assert type(c.beta) is float and type(c.updates_per_step) is int


def test_nav_settings_are_typed_and_route_learner_fields():
    from reil.protocols.nav import NavSettings

    s = NavSettings.from_preset("cpu", prev_action="true", latent="12", alpha="0.3", bc="0")
    assert (s.prev_action, s.latent) == (True, 12)
    assert s.config == {"alpha": 0.3, "bc": False}
    with pytest.raises(ValueError, match="max_steps must be an integer"):
        NavSettings.from_preset("cpu", max_steps=40.5)
    with pytest.raises(ValueError, match="did you mean latent"):
        NavSettings.from_preset("cpu", latnet=3)


# ------------------------------------------------------------------ reil config show, --config
def test_config_show_lists_every_field_with_type_default_and_doc(tmp_path):
    from reil.algorithms.fields import field_types

    r = reil("config", "show", "--algo", "hg-dagger", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = {ln.split()[0]: ln.split(None, 3) for ln in r.stdout.splitlines() if ln and not ln.startswith("#")}
    assert set(rows) == set(field_types(ReILConfig)) - {"algo"}
    assert rows["critic"][1:3] == ["bool", "false"]  # hg-dagger's value, not the dataclass default
    assert rows["hidden"][1] == "list[int]" and rows["squash"][1] == "tanh|clip"
    assert rows["gamma"][3].startswith("Discount factor")
    nav = reil("config", "show", "--family", "nav", "--preset", "cpu", cwd=tmp_path)
    assert nav.returncode == 0, nav.stderr
    names = [ln.split()[0] for ln in nav.stdout.splitlines() if ln and not ln.startswith("#")]
    assert {"latent", "demo", "max_steps", "alpha"} <= set(names) and len(names) == len(set(names))
    general = reil("config", "show", "--family", "general", cwd=tmp_path)
    assert general.returncode == 0 and "derived" in general.stdout
    assert_refused(reil("config", "show", "--family", "atari", cwd=tmp_path), "unknown family")
    assert_refused(reil("config", "show", "--algo", "dagger", cwd=tmp_path), "unknown algorithm")


def test_config_file_round_trip_and_set_wins(tmp_path):
    shown = reil("config", "show", "--algo", "reil-only-rl", "--json", cwd=tmp_path)
    assert shown.returncode == 0, shown.stderr
    values = json.loads(shown.stdout)
    assert make_config("reil-only-rl", "cartpole", **values) == make_config("reil-only-rl", "cartpole")
    # a YAML file, edited, then --set over it; the run records the typed values
    import yaml

    values.update(bc=False, hidden=[64, 64], updates_per_step=1, beta=0.5)
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(values))
    run = tmp_path / "run"
    r = reil("train", "cartpole", "--algo", "reil", "--config", "c.yaml", "--set", "beta=0.25", "--budget", "30",
             "--run-dir", str(run), "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    config = json.loads((run / "run.json").read_text())["config"]
    assert config["bc"] is False and config["hidden"] == [64, 64] and config["beta"] == 0.25
    assert config["updates_per_step"] == 1 and config["algo"] == "reil"
    rows = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows and all(row["losses/bc"] == 0.0 for row in rows), "bc=false must turn the BC term off"

    # a resumed run refuses the options it would otherwise ignore, and leaves the run alone
    before = listing(run)
    for args, needle in [(("--budget", "60"), "--budget"), (("--set", "beta=0.1"), "--set"), (("--seed", "1"), "--seed"),
                         (("--algo", "iarl"), "--algo"), (("--config", "c.yaml"), "--config")]:
        assert_refused(reil("train", "--resume", str(run), *args, cwd=tmp_path), needle)
        assert listing(run) == before
