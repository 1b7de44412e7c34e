"""Navigation teleop learns: the sequence agent acts, each episode is stored and trained on
between episodes while the window keeps drawing, and the run directory resumes the learner."""
from __future__ import annotations

import time

import gymnasium as gym
import jax
import numpy as np
import pygame

import reil  # noqa: F401
from reil.data.dataset import DatasetWriter, load_transitions
from reil.data.rundir import RunDir
from reil.protocols.nav import NavRun, NavSettings, SequenceAgent, create_run, run_spec
from reil.supervisors.human import NAV_CONTROLS, HumanSupervisor, KeyboardTeleop
from reil.teleop.nav import NavSession
from reil.teleop.window import PacedEnv, TeleopWindow, nav_scene

TINY = NavSettings(latent=8, tc_length=4, tc_filters=4, critic_hidden=8, batch_size=2, epochs_per_episode=64,
                   chunk_blocks=1, max_steps=6)
FAST = 100.0  # x the 2 Hz control rate


def key(kind, k):
    return pygame.event.Event(kind, key=k, mod=0, unicode="", scancode=0)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(jax.device_get(tree))]


def test_nav_session_trains_between_episodes_keeps_drawing_and_resumes_the_same_learner(tmp_path):
    rd = create_run(tmp_path / "run", run_spec(["oa"], "reil", 0, TINY, protocol="teleop", memory_capacity=4))
    human = HumanSupervisor([KeyboardTeleop(NAV_CONTROLS)])
    window = TeleopWindow(human, nav_scene)
    pygame.event.clear()
    inner = gym.make("reil/NavObstacleAvoidance-v0")
    ds = DatasetWriter.open(tmp_path / "ds", inner, "nav-oa")
    env = PacedEnv(inner, window, 2.0, FAST)
    between_runs: list[tuple[str, float, float]] = []  # (status, seconds, fps)

    def between(work, status=""):
        frames, t0 = window.frame_count, time.perf_counter()
        out = window.run_while(work, status)
        dt = time.perf_counter() - t0
        between_runs.append((status, dt, (window.frame_count - frames) / dt))
        return out

    session = NavSession(env, human, run_dir=rd, dataset=ds, train_mode="none", between=between)
    # the person holds Space from after step 1 to after step 3: steps 3 and 4 are theirs
    script = {1: [key(pygame.KEYDOWN, pygame.K_SPACE)], 3: [key(pygame.KEYUP, pygame.K_SPACE)]}

    def on_step(s, n=[0]):
        for e in script.get(n[0] % 100, []):
            pygame.event.post(e)
        n[0] += 1

    try:
        assert isinstance(session.agent, SequenceAgent)
        before = _leaves(session.nav.state.actor)
        r1 = session.run_one(on_step)
        after_first = _leaves(session.nav.state.actor)
        assert any(not np.array_equal(a, b) for a, b in zip(before, after_first)), "no training after episode 1"
        r2 = session.run_one()
        final = _leaves(session.nav.state)
        assert int(session.nav.memory.size) == 2
    finally:
        session.close()
        window.close()

    tr = load_transitions(tmp_path / "ds")
    assert len(tr) == len(r1.steps) + len(r2.steps)
    assert DatasetWriter.open(tmp_path / "ds", gym.make("reil/NavObstacleAvoidance-v0"), "nav-oa").total_episodes == 2
    assert np.abs(tr.agent_action).sum() > 0  # the sequence agent proposed, not a zero agent
    assert tr.f_demo[:len(r1.steps)].sum() >= 1

    training = [x for x in between_runs if x[0].startswith("training:")]
    assert len(training) == 2
    print(f"\nfps while training between episodes: {[round(x[2], 1) for x in training]} "
          f"over {[round(x[1], 2) for x in training]} s; while compiling at start: "
          f"{[round(x[2], 1) for x in between_runs if x[0].startswith('compiling')]}")
    for _, seconds, fps in training:  # each: 64 epochs of compiled chunks (compiled before episode 1)
        assert seconds > 0.2 and fps >= 30.0

    resumed = NavRun(RunDir.open(tmp_path / "run"))
    assert resumed.counters["episodes"] == 2 and int(resumed.memory.size) == 2
    for a, b in zip(final, _leaves(resumed.state)):
        np.testing.assert_array_equal(a, b)
    assert len(RunDir.open(tmp_path / "run").read_metrics()) == 2


def test_nav_teleop_acts_after_compiling_only_the_acting_step_and_trains_after_the_first_episode(tmp_path):
    """`reil teleop nav`'s start: the preparing screen compiles the acting step only, the
    training step compiles in a thread during the first episode, and that episode still trains."""
    rd = create_run(tmp_path / "run", run_spec(["oa"], "reil", 0, TINY, protocol="teleop", memory_capacity=4))
    human = HumanSupervisor([KeyboardTeleop(NAV_CONTROLS)])
    window = TeleopWindow(human, nav_scene)
    pygame.event.clear()
    env = PacedEnv(gym.make("reil/NavObstacleAvoidance-v0"), window, 2.0, FAST)
    session = NavSession(env, human, run_dir=rd, train_mode="none", between=window.run_while)
    session.compile_in_background = True
    statuses = []
    try:
        stages = session.preparation()
        assert [label for label, _ in stages] == ["compiling the acting step"]
        window.prepare(stages)
        before = _leaves(session.nav.state.actor)
        r = session.run_one(lambda s: statuses.append(session.learner_status()))
        assert any(not np.array_equal(a, b) for a, b in zip(before, _leaves(session.nav.state.actor)))
        assert not session._compile_thread.is_alive()
    finally:
        session.close()
        window.close()
    assert len(r.steps) == TINY.max_steps
    assert all(s.split(":")[0] in ("compiling", "waiting") for s in statuses)
    assert session.learner_status().startswith("waiting: trains when this episode ends (1 episode in memory")
