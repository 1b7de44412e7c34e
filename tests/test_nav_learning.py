"""A short navigation learning check on the real MuJoCo task: offline behaviour cloning of a
small MimeticSNAIL on whole-task supervisor episodes of obstacle avoidance.

What a few dozen updates teach on a CPU (see docs/results/nav/README.md, the BC probe): the
supervisor's forward speed, which is enough for the supervisor's progress rule to stop taking
over every few steps; not yet the steering. The check asserts exactly that, against the
untrained actor of the same seed: a broken BC term, target or label alignment fails it."""
import jax
import numpy as np
import pytest

from reil.protocols.nav import NavSettings, evaluate, expert_memory, train_offline

SMALL = NavSettings(latent=16, tc_length=8, tc_filters=8, critic_hidden=16, batch_size=8, chunk_blocks=1,
                    demo="none", max_steps=40)


def drive(learner, state, n=3):
    """Mean supervised steps per episode and the agent's mean proposed speed on its own steps,
    with the supervisor watching (`reil.protocols.nav.evaluate`)."""
    v = []
    rows = evaluate(learner, state, ["oa"], n, seed=0, settings=SMALL,
                    on_episode=lambda ep: v.extend(s.agent_action[0] for s in ep.steps if s.f_demo < 0.5))
    return float(np.mean([r["supervised_steps"] for r in rows])), float(np.mean(v))


@pytest.fixture(scope="module")
def demos():
    return expert_memory("oa", 8, SMALL)


def test_offline_bc_on_supervisor_episodes_learns_its_speed_and_cuts_take_overs(demos):
    d = jax.tree.map(np.asarray, demos.data)
    frames = np.arange(d.action.shape[1])[None] < d.ep_len[:, None]  # no demonstration part: episode frames
    expert_v = float(d.action[..., 0][frames].mean())
    untrained = train_offline("hg-dagger", demos, 0, seed=0, settings=SMALL)
    trained = train_offline("hg-dagger", demos, 60, seed=0, settings=SMALL)
    sup0, v0 = drive(*untrained[:2])
    sup1, v1 = drive(*trained[:2])
    assert not jax.tree.all(jax.tree.map(lambda a, b: bool(np.all(a == b)), untrained[1].actor, trained[1].actor))
    print(f"supervised steps {sup0:.1f} -> {sup1:.1f}, agent v {v0:.3f} -> {v1:.3f}, expert v {expert_v}")
    assert sup1 <= 0.6 * sup0
    assert abs(v1 - expert_v) < 0.5 * abs(v0 - expert_v)
