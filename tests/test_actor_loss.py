"""Actor objective per variant (SPEC 2) and gradient isolation between actor and critics."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reil.algorithms.config import ALGORITHMS, make_config
from reil.algorithms.reil import Learner
from reil.data.buffer import Batch


def batch(f_demo, seed=0):
    n = len(f_demo)
    rng = np.random.default_rng(seed)
    f = jnp.asarray(f_demo, jnp.float32)
    return Batch(obs=jnp.asarray(rng.standard_normal((n, 4)), jnp.float32),
                 action=jnp.asarray(rng.uniform(-1, 1, (n, 1)), jnp.float32), r_task=jnp.ones(n),
                 next_obs=jnp.asarray(rng.standard_normal((n, 4)), jnp.float32), terminated=jnp.zeros(n),
                 f_demo=f, f_demo_next=f)


def setup(algo, **kw):
    learner = Learner(make_config(algo, "cartpole", **kw), 4, 1)
    return learner, learner.init(jax.random.PRNGKey(0))


def bc_only_loss(learner, state, b):
    return float(learner.actor_loss(state.actor, state.critic, b, use_q=False)[0])


def test_bc_weights_are_one_on_supervisor_rows_and_beta_on_agent_rows():
    learner, state = setup("reil", beta=0.3)
    f = np.array([1, 0, 1, 0, 0, 1], np.float32)
    b = batch(f)
    pi = np.asarray(learner.pi(state.actor, b.obs))
    err = np.sum((pi - np.asarray(b.action)) ** 2, axis=-1)
    expected = np.mean(np.where(f == 1, 1.0, 0.3) * err)
    assert bc_only_loss(learner, state, b) == pytest.approx(expected, rel=1e-5)


def test_actor_loss_is_minus_alpha_q_plus_weighted_bc():
    learner, state = setup("reil")
    b = batch(np.array([1, 0, 0, 1], np.float32))
    pi = learner.pi(state.actor, b.obs)
    q1 = np.asarray(learner.q(state.critic, b.obs, pi))[0]
    w = np.where(np.asarray(b.f_demo) == 1, 1.0, 0.1)
    err = np.sum((np.asarray(pi) - np.asarray(b.action)) ** 2, axis=-1)
    loss = float(learner.actor_loss(state.actor, state.critic, b, use_q=True)[0])
    assert loss == pytest.approx(np.mean(-0.05 * q1 + w * err), rel=1e-5)


def test_hg_dagger_ignores_agent_rows():
    learner, state = setup("hg-dagger")
    f = np.array([1, 0, 1, 0], np.float32)
    b1, b2 = batch(f, seed=0), batch(f, seed=0)
    b2 = b2._replace(action=b2.action.at[1].set(0.9).at[3].set(-0.9))  # change agent rows only
    g = lambda bb: jax.grad(lambda p: learner.actor_loss(p, state.critic, bb, use_q=False)[0])(state.actor)  # noqa: E731
    for x, y in zip(jax.tree.leaves(g(b1)), jax.tree.leaves(g(b2))):
        np.testing.assert_allclose(x, y, atol=1e-7)
    assert learner.config.sample_from == "supervisor" and not learner.config.critic


def test_only_rl_has_no_bc_term():
    learner, state = setup("reil-only-rl")
    b = batch(np.array([1, 0, 1, 0], np.float32))
    b2 = b._replace(action=-b.action)
    l1 = float(learner.actor_loss(state.actor, state.critic, b, use_q=True)[0])
    l2 = float(learner.actor_loss(state.actor, state.critic, b2, use_q=True)[0])
    assert l1 == l2
    assert bc_only_loss(learner, state, b) == 0.0


def test_iarl_uses_one_minus_f_demo_reward_no_omega_int_and_beta_zero():
    c = make_config("iarl", "cartpole")
    assert c.reward == "iarl" and not c.use_omega_int and c.beta == 0.0 and c.critic


def test_only_bc_has_no_critic_and_beta_weighting():
    c = make_config("reil-only-bc", "cartpole")
    assert not c.critic and c.bc and c.beta == 0.1


@pytest.mark.parametrize("algo", [a for a in ALGORITHMS if make_config(a).critic])
def test_critic_update_moves_no_actor_parameter(algo):
    learner, state = setup(algo)
    new, _ = learner.update_critic(state, batch(np.array([1, 0, 0, 1], np.float32)), jnp.ones((4, 1)))
    for a, b in zip(jax.tree.leaves(state.actor), jax.tree.leaves(new.actor)):
        np.testing.assert_array_equal(a, b)
    assert any(np.any(a != b) for a, b in zip(jax.tree.leaves(state.critic), jax.tree.leaves(new.critic)))
    for a, b in zip(jax.tree.leaves(state.critic_target), jax.tree.leaves(new.critic_target)):
        np.testing.assert_array_equal(a, b)  # targets move only by Polyak averaging


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_actor_update_moves_no_critic_parameter(algo):
    learner, state = setup(algo)
    new, _ = learner.update_actor(state, batch(np.array([1, 0, 0, 1], np.float32)))
    for a, b in zip(jax.tree.leaves(state.critic), jax.tree.leaves(new.critic)):
        np.testing.assert_array_equal(a, b)
    assert any(np.any(a != b) for a, b in zip(jax.tree.leaves(state.actor), jax.tree.leaves(new.actor)))


def test_target_networks_get_no_gradient():
    learner, state = setup("reil")
    b = batch(np.array([1, 0, 0, 1], np.float32))
    def loss(targets):
        s = state._replace(actor_target=targets[0], critic_target=targets[1])
        return learner.critic_loss(s.critic, s, b, jnp.ones((4, 1)))[0]

    g = jax.grad(loss)((state.actor_target, state.critic_target))
    for leaf in jax.tree.leaves(g):
        np.testing.assert_array_equal(leaf, 0)


def test_actor_updates_every_policy_delay_critic_updates():
    learner, state = setup("reil")
    from reil.data.buffer import buffer_add, buffer_init

    buf = buffer_init(64, 4, 1)
    for row in zip(*batch(np.ones(30, np.float32))):
        buf = buffer_add(buf, Batch(*row))
    s1, _ = learner.train(state, buf, jax.random.PRNGKey(0), 1)  # step 1: critic only
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(state.actor), jax.tree.leaves(s1.actor)))
    s2, _ = learner.train(s1, buf, jax.random.PRNGKey(1), 1)  # step 2: critic and actor
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(s1.actor), jax.tree.leaves(s2.actor)))
