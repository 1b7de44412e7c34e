"""`reil export` and `reil.load_policy`: the acting policy alone, as an ONNX file that
onnxruntime runs or a `jax.export` artefact, for both families (the MLP actor of CartPole and
`reil.ReIL` runs; navigation's MimeticSNAIL with its cache as explicit state), and the
TensorBoard of a run as the field's tools write it (`charts/SPS`, the configuration as text,
`eval/*` curves of `reil eval`).

Tolerance of ONNX against JAX: rtol 1e-5, atol 1e-6 on actions. Both run the same float32
graph, but onnxruntime and XLA fuse and order the sums of the 100-wide layers differently
(measured: at most 1.1e-7 apart on CartPole's tanh-bounded actions in [-1, 1], 4e-8 on
navigation's); 1e-6 is about eight float32 ulps at 1.0, far below any action difference a
robot could act on, and far above the rounding. The `jax.export` artefact runs XLA's own code
for the same function and is held to the same bounds.
"""
from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import reil
from reil.cli.main import main
from reil.data.events import read_scalars, read_texts
from reil.data.rundir import RunDir

RTOL, ATOL = 1e-5, 1e-6
TINY_CARTPOLE = ["--budget", "300", "--set", "updates_per_step=1"]


def recorded_observations(policy, n_steps: int = 150) -> np.ndarray:
    """Observations of CartPole episodes driven by `policy` (restarted when one ends)."""
    env = gym.make("reil/ContinuousCartPole-v0")
    obs, _ = env.reset(seed=3)
    out = []
    for _ in range(n_steps):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(policy(obs))
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    return np.asarray(out, np.float32)


@pytest.fixture(scope="module")
def cartpole(tmp_path_factory):
    """A `reil train cartpole` run of 300 steps, exported in both formats."""
    tmp = tmp_path_factory.mktemp("export")
    run = tmp / "run"
    assert main(["train", "cartpole", "--run-dir", str(run), *TINY_CARTPOLE]) == 0
    assert main(["export", str(run), "--out", str(tmp / "policy.onnx")]) == 0
    assert main(["export", str(run), "--out", str(tmp / "policy.jax"), "--format", "jax"]) == 0
    return tmp, run


@pytest.mark.slow  # it makes the module's CartPole run (about 14 CPU-seconds, mostly XLA compiling the engine)
def test_cartpole_onnx_run_by_onnxruntime_alone_matches_the_jax_policy(cartpole):
    import onnxruntime as ort

    tmp, run = cartpole
    jax_policy = reil.load_policy(run)
    obs = recorded_observations(jax_policy)
    sess = ort.InferenceSession(str(tmp / "policy.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["obs"] and [o.name for o in sess.get_outputs()] == ["action"]
    (onnx_actions,) = sess.run(["action"], {"obs": obs})
    want = jax_policy(obs)
    assert onnx_actions.shape == want.shape == (len(obs), 1)
    np.testing.assert_allclose(onnx_actions, want, rtol=RTOL, atol=ATOL)
    assert np.ptp(want) > 1e-3, "setup: the recorded observations give one action only"


def test_the_onnx_file_holds_the_actor_alone_and_the_spaces_in_its_metadata(cartpole):
    import jax
    import onnx

    tmp, run = cartpole
    model = onnx.load(str(tmp / "policy.onnx"))
    policy = reil.load_policy(run)
    n_actor = sum(int(np.size(x)) for x in jax.tree.leaves(policy.params))
    n_onnx = sum(int(np.prod(t.dims)) for t in model.graph.initializer)
    # no critic, target network, optimiser state or replay memory: the actor's numbers and a few constants
    assert n_actor <= n_onnx < n_actor + 16, (n_actor, n_onnx)
    props = {p.key: p.value for p in model.metadata_props}
    meta = json.loads(props["reil"])
    assert meta["family"] == "mlp" and meta["task"] == "cartpole" and meta["source"]["env_steps"] == 300
    assert meta["observation"]["shape"] == [4] and meta["observation"]["normalisation"] is None
    assert meta["observation"]["low"][1::2] == [None, None]  # the velocities are unbounded
    assert meta["action"] == {"shape": [1], "dtype": "float32", "names": None, "low": [-1.0], "high": [1.0]}
    assert json.loads(props["reil.observation"]) == meta["observation"]


@pytest.mark.parametrize("source", ["run dir", "checkpoint", "onnx", "jax"])
def test_load_policy_reads_every_form_batched_and_unbatched(cartpole, source):
    tmp, run = cartpole
    path = {"run dir": run, "checkpoint": run / "checkpoint.msgpack", "onnx": tmp / "policy.onnx",
            "jax": tmp / "policy.jax"}[source]
    policy, ref = reil.load_policy(path), reil.load_policy(run)
    obs = recorded_observations(ref, 40)
    batch = policy(obs)
    assert isinstance(batch, np.ndarray) and batch.shape == (40, 1)
    np.testing.assert_allclose(batch, ref(obs), rtol=RTOL, atol=ATOL)
    one = policy(obs[7])
    assert one.shape == (1,) and np.allclose(one, batch[7], rtol=RTOL, atol=ATOL)
    with pytest.raises(ValueError, match="observations of shape"):
        policy(np.zeros(3))


def test_a_reil_api_run_exports_too(tmp_path):
    from reil.api import export_policy

    sup = reil.Supervisor.from_functions(lambda o: np.array([0.0]), takes_over=lambda o: False)
    agent = reil.ReIL(gym.make("Pendulum-v1"), sup, reward_bounds=(-16.3, 0.0), run_dir=tmp_path / "run",
                      config={"updates_per_step": 1, "batch_size": 8, "hidden": [16, 16]})
    agent.learn(total_env_steps=5)
    meta = export_policy(tmp_path / "run", tmp_path / "p.onnx")
    assert meta["action"]["low"] == [-2.0] and meta["observation"]["shape"] == [3]
    obs = np.random.default_rng(0).uniform(-1, 1, (20, 3)).astype(np.float32)
    np.testing.assert_allclose(reil.load_policy(tmp_path / "p.onnx")(obs), agent.policy(obs), rtol=RTOL, atol=ATOL)


# ----------------------------------------------------------------------------- the sequence model
def _nav_frames(n: int):
    """`n` camera frames of an obstacle-avoidance episode, the robot driving ahead, and its actions."""
    env = gym.make("reil/NavObstacleAvoidance-v0")
    obs, _ = env.reset(seed=0)
    frames, actions = [], []
    for k in range(n):
        a = np.array([0.1, 0.2 * np.sin(k)], np.float32)
        frames.append(obs)
        actions.append(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    return np.asarray(frames), np.asarray(actions)


@pytest.mark.slow
def test_a_nav_run_exports_to_onnx_and_jax_that_match_its_policy_on_recorded_frames(tmp_path, capsys):
    """A navigation run directory at the smallest sizes, checkpointed with a recorded
    demonstration by the protocol's own `NavRun` (no learning: the export is under test), then
    `reil export` (both formats) and `reil.load_policy`: the ONNX file in onnxruntime and the
    `jax.export` one give the run's actions and `P(f_tf)` on camera frames after that
    demonstration, two episodes, `reset` on each first tick and the state fed back; the model
    reads `a_{t-1}` too (`prev_action`), so every input of the tick is exercised.
    About 25 CPU-seconds, most of them `NavRun` compiling the learner's initialisation."""
    from reil.protocols.nav import NavRun, NavSettings, create_run, run_spec

    settings = NavSettings.from_preset("cpu", latent=8, tc_length=4, tc_filters=4, critic_hidden=8, batch_size=2,
                                       max_steps=8, prev_action=True)  # every input of the tick is read
    rd = create_run(tmp_path / "nav", run_spec(["oa"], "reil", 0, settings, protocol="online", memory_capacity=2,
                                               episodes=1))
    frames, actions = _nav_frames(10)
    run = NavRun(rd)
    run.demos["oa"] = {"obs": frames[:4], "action": actions[:4], "f_demo": np.ones(4, np.float32),
                       "f_s": np.zeros(4, np.float32)}
    run.checkpoint()
    capsys.readouterr()
    assert main(["export", str(rd.path), "--out", str(tmp_path / "nav.onnx")]) == 0
    assert json.loads(capsys.readouterr().out)["family"] == "sequence"
    assert main(["export", str(rd.path), "--out", str(tmp_path / "nav.jax"), "--format", "jax"]) == 0
    ref = reil.load_policy(rd.path)
    exported = {fmt: reil.load_policy(tmp_path / f"nav.{fmt}") for fmt in ("onnx", "jax")}
    meta = exported["onnx"].meta
    assert meta["family"] == "sequence" and meta["task"] == "nav-oa" and meta["demo_len"] == 4
    assert meta["action"]["low"] == pytest.approx([-0.1, -0.4]) and meta["observation"]["shape"] == [30, 40, 3]
    assert exported["jax"].meta == meta
    for episode in range(2):
        for policy in (ref, *exported.values()):
            policy.reset()
        for k, frame in enumerate(frames[4:]):
            f_prev = float(k in (2, 3))  # the supervisor drove ticks 2 and 3
            a, p = ref.act(frame, f_prev)
            for fmt, policy in exported.items():
                b, q = policy.act(frame, f_prev)
                np.testing.assert_allclose(b, a, rtol=RTOL, atol=ATOL, err_msg=f"{fmt} episode {episode} tick {k}")
                assert q == pytest.approx(p, rel=RTOL, abs=ATOL), (fmt, episode, k)
    assert np.ptp([ref(f)[1] for f in frames[4:7]]) > 0, "setup: the frames give one action only"
    policy = exported["onnx"]
    policy.reset()
    for _ in range(meta["max_episode_steps"]):
        policy(frames[0])
    with pytest.raises(RuntimeError, match=f"at most {meta['max_episode_steps']} ticks"):
        policy(frames[0])
    with pytest.raises(ValueError, match="one observation of shape"):
        policy(frames[:2])


# ----------------------------------------------------------------------------- refusals
def _refused(capsys, argv, code=2) -> str:
    capsys.readouterr()
    assert main(argv) == code
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    return err[0]


def test_bad_exports_are_one_line_and_write_nothing(tmp_path, capsys, cartpole):
    _, run = cartpole
    out = tmp_path / "p.onnx"
    (tmp_path / "empty").mkdir()
    no_ckpt = tmp_path / "no-checkpoint"
    no_ckpt.mkdir()
    (no_ckpt / "run.json").write_text((run / "run.json").read_text())
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "run.json").write_text(json.dumps({**json.loads((run / "run.json").read_text()), "task": "not-here"}))
    (foreign / "checkpoint.msgpack").write_bytes((run / "checkpoint.msgpack").read_bytes())
    cases = {
        "not a run dir": (["export", str(tmp_path / "empty"), "--out", str(out)], "not a reil run directory"),
        "missing": (["export", str(tmp_path / "nope"), "--out", str(out)], "run directory not found"),
        "no checkpoint": (["export", str(no_ckpt), "--out", str(out)], "no checkpoint"),
        "format": (["export", str(run), "--out", str(out), "--format", "tflite"], "unknown --format 'tflite'"),
        "family": (["export", str(foreign), "--out", str(out)], "cannot export a run of task 'not-here'"),
        "task": (["export", str(run), "--out", str(out), "--task", "oa"], "--task picks a navigation run"),
    }
    for name, (argv, says) in cases.items():
        line = _refused(capsys, argv)
        assert line.startswith("reil export: error: ") and says in line, (name, line)
    (tmp_path / "file").write_text("")
    line = _refused(capsys, ["export", str(run), "--out", str(tmp_path / "file" / "p.onnx")], code=1)
    assert line.startswith("reil export: error: cannot write"), line
    assert not out.exists() and not list(tmp_path.glob("**/*.onnx"))


def test_load_policy_refuses_a_foreign_file_in_one_line(tmp_path):
    (tmp_path / "x.onnx").write_bytes(b"not onnx")
    with pytest.raises(ValueError, match="not a loadable ONNX file"):
        reil.load_policy(tmp_path / "x.onnx")
    with pytest.raises(FileNotFoundError, match="no run directory, checkpoint or policy file"):
        reil.load_policy(tmp_path / "missing.onnx")


# ----------------------------------------------------------------------------- TensorBoard
def test_a_run_logs_sps_per_episode_and_its_config_once_as_text(cartpole):
    _, run = cartpole
    scalars = read_scalars(run / "tb")
    rows = RunDir.open(run).read_metrics()
    sps = [(step, v) for tag, step, v in scalars if tag == "charts/SPS"]
    assert [s for s, _ in sps] == [r["env_steps_total"] for r in rows]
    assert all(v == pytest.approx(r["env_steps_total"] / r["wall_time_s"], rel=1e-6) for (_, v), r in zip(sps, rows))
    texts = read_texts(run / "tb")
    assert [(t, s) for t, s, _ in texts] == [("hyperparameters/text_summary", 0)]
    table = texts[0][2].splitlines()
    assert table[:2] == ["|param|value|", "|-|-|"]
    assert "|config.beta|0.1|" in table and "|task|cartpole|" in table and "|budget|300|" in table
    assert "|config.updates_per_step|1|" in table


def test_a_resume_before_any_checkpoint_writes_the_config_text_again_and_after_one_never_twice(tmp_path):
    from reil.data.events import ScalarWriter, keep_steps_upto

    tb = ScalarWriter(tmp_path)
    tb.add_text("hyperparameters", "|param|value|", 0)
    tb.add_scalars({"charts/SPS": 10.0}, 5)
    tb.close()
    assert ScalarWriter(tmp_path).has_text("hyperparameters")  # a resumed process sees it: not written twice
    keep_steps_upto(tmp_path, 5)
    assert read_texts(tmp_path) == [("hyperparameters/text_summary", 0, "|param|value|")]
    assert read_scalars(tmp_path) == [("charts/SPS", 5, 10.0)]  # the text is no scalar
    keep_steps_upto(tmp_path, -1)  # no checkpoint: the resumed run starts again and logs it again
    assert not ScalarWriter(tmp_path).has_text("hyperparameters")


def test_reil_eval_draws_eval_curves_at_the_checkpoint_step_and_a_repeat_replaces_its_points(cartpole, capsys):
    _, run = cartpole
    before = [s for s in read_scalars(run / "tb") if not s[0].startswith("eval/")]
    for episodes in (2, 3):
        capsys.readouterr()
        assert main(["eval", str(run), "--episodes", str(episodes)]) == 0
        result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    evals = sorted(s for s in read_scalars(run / "tb") if s[0].startswith("eval/"))
    assert evals == [("eval/failures", 300, float(result["failures"])),
                     ("eval/mean_length", 300, result["mean_length"])]
    assert [s for s in read_scalars(run / "tb") if not s[0].startswith("eval/")] == before  # the run's own untouched
    n = len(list((run / "tb").iterdir()))
    assert main(["eval", str(run), "--episodes", "1", "--no-tensorboard"]) == 0
    assert len(list((run / "tb").iterdir())) == n
