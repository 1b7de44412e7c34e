"""The authors' code's readings of the paper (`AUTHORS_CODE`, diagnostics): each does what its
config field says, on hand-built numbers, and the defaults stay SPEC 2/3 and TD3."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import kstest

from reil.algorithms.config import AUTHORS_CODE, PROFILES, ReILConfig, make_config
from reil.algorithms.reil import Learner
from reil.data.buffer import Batch, buffer_add, buffer_init
from reil.interaction.loop import exploration_gain, exploration_offset


def batch(n=24, seed=0):
    rng = np.random.default_rng(seed)
    return Batch(obs=jnp.asarray(rng.standard_normal((n, 4)), jnp.float32),
                 action=jnp.asarray(rng.uniform(-1, 1, (n, 1)), jnp.float32), r_task=jnp.ones(n),
                 next_obs=jnp.asarray(rng.standard_normal((n, 4)), jnp.float32), terminated=jnp.zeros(n),
                 f_demo=jnp.asarray(rng.integers(0, 2, n), jnp.float32), f_demo_next=jnp.zeros(n))


def learner_and_state(algo="reil", **kw):
    learner = Learner(make_config(algo, "cartpole", **kw), 4, 1)
    return learner, learner.init(jax.random.PRNGKey(0))


def memory(n=40):
    buf = buffer_init(64, 4, 1)
    for row in zip(*batch(n)):
        buf = buffer_add(buf, Batch(*row))
    return buf


def assert_same_learner(got, want, rtol=1e-5, atol=1e-6):
    # two programs (train's scan, the hand-made sequence) round differently on different CPUs
    for name in ("actor", "critic", "actor_target", "critic_target"):
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=name),
                     getattr(got, name), getattr(want, name))


def leaves_equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_defaults_are_spec_and_td3_and_the_preset_sets_the_authors_readings():
    c = make_config("reil", "cartpole")
    assert (c.exploration_noise_form, c.target_noise_form, c.twin_critic_init, c.actor_every_update) == (
        "additive", "td3", "independent", False)
    assert (c.critic_target_form, c.supervisor_rows, c.time_limit, c.success_rule) == (
        "per_row", "drawn", "truncate", "consecutive")
    a = make_config("reil", "cartpole", **AUTHORS_CODE)
    assert (a.exploration_noise_form, a.target_noise_form, a.twin_critic_init, a.actor_every_update) == (
        "mixture", "mixture", "copy", True)
    assert (a.critic_target_form, a.supervisor_rows, a.time_limit, a.success_rule) == (
        "broadcast", "masked", "terminal", "mean_segment")
    assert ReILConfig.from_dict(a.to_dict()) == a
    assert PROFILES["authors"] == AUTHORS_CODE and PROFILES["paper"] == {}


@pytest.mark.parametrize("bad, message", [
    (dict(exploration_noise_form="gauss"), "exploration_noise_form"), (dict(target_noise_form="ou"), "target_noise_form"),
    (dict(twin_critic_init="same"), "twin_critic_init"), (dict(actor_every_update="yes"), "actor_every_update"),
    (dict(exploration_noise_form="mixture", exploration_noise=1.5), "exploration_noise is a 'mixture' weight"),
    (dict(target_noise_form="mixture", target_noise=1.5), "target_noise is a 'mixture' weight"),
])
def test_bad_values_are_refused_with_the_field_named(bad, message):
    with pytest.raises(ValueError, match=message):
        make_config("reil", "cartpole", **bad)


def test_a_weight_above_one_is_legal_for_the_noise_that_is_not_a_mixture():
    # TD3 smoothing noise (a std, clipped) may exceed 1 beside mixture exploration, and the other way round.
    c = make_config("reil", "cartpole", exploration_noise_form="mixture", target_noise=1.5)
    assert (c.exploration_noise, c.target_noise) == (0.2, 1.5)
    c = make_config("reil", "cartpole", target_noise_form="mixture", exploration_noise=1.5)
    assert (c.exploration_noise, c.target_noise) == (1.5, 0.2)


def test_additive_noise_is_the_scaled_normal_and_mixture_is_a_uniform_blend():
    z = np.array([[-1.0], [0.0], [2.0]])
    assert exploration_gain("additive", 0.2) == 1.0
    # the scale std * half range in float32, as the loop has always had it, times the float64 draw
    np.testing.assert_array_equal(exploration_offset("additive", 0.2, [-1.0], [1.0], z), np.float32(0.2) * z)
    # the authors' NNActor.forward: (1 - noise) * action + noise * U(-1, 1)
    assert exploration_gain("mixture", 0.2) == np.float32(0.8)
    off = exploration_offset("mixture", 0.2, [-1.0], [1.0], z)
    np.testing.assert_allclose(off[1], 0.0, atol=1e-12)  # the median normal draw is the middle action
    assert np.all(np.abs(exploration_offset("mixture", 0.2, [-1.0], [1.0], np.array([[-40.0], [40.0]]))) <= 0.2)
    draws = exploration_offset("mixture", 0.2, [-1.0], [1.0], np.random.default_rng(0).standard_normal(20_000))
    assert kstest(draws, "uniform", args=(-0.2, 0.4)).pvalue > 0.01  # U(-0.2, 0.2)
    # other bounds: the uniform spans the action box
    off = exploration_offset("mixture", 0.5, [0.0], [4.0], np.array([-40.0, 40.0]))
    np.testing.assert_allclose(off, [0.0, 2.0], atol=1e-9)


def test_mixture_target_noise_is_one_uniform_draw_per_minibatch():
    learner, state = learner_and_state(target_noise_form="mixture")
    b, z = batch(), jnp.asarray(np.random.default_rng(1).standard_normal((24, 1)), jnp.float32)
    c = learner.config
    pi_next = learner.pi(state.actor_target, b.next_obs)
    u = jax.scipy.special.ndtr(z[0])  # row 0's draw serves every row
    next_action = (1 - c.target_noise) * pi_next + c.target_noise * (-1.0 + 2.0 * u)
    next_q = jnp.min(learner.q(state.critic_target, b.next_obs, next_action), axis=0)
    # no take-over and no task end in this batch: y = R_task + gamma * min Q'
    b = b._replace(f_demo=jnp.zeros(24))
    y = learner.critic_targets(state, b, z)
    np.testing.assert_allclose(y, 1.0 + c.gamma * next_q, rtol=1e-6)
    # the other rows' draws do not matter
    np.testing.assert_array_equal(y, learner.critic_targets(state, b, z.at[1:].set(5.0)))


def test_copied_twin_critics_start_and_stay_equal():
    learner, state = learner_and_state(twin_critic_init="copy")
    _, spec = learner_and_state()
    assert leaves_equal(spec.actor, state.actor)  # the actor's initialisation does not change
    assert not leaves_equal(jax.tree.map(lambda x: x[0], spec.critic), jax.tree.map(lambda x: x[1], spec.critic))
    first = lambda t: jax.tree.map(lambda x: x[0], t)  # noqa: E731
    second = lambda t: jax.tree.map(lambda x: x[1], t)  # noqa: E731
    assert leaves_equal(first(state.critic), second(state.critic))
    buf = memory()
    state, _ = learner.train(state, buf, jax.random.PRNGKey(3), 50)
    assert leaves_equal(first(state.critic), second(state.critic))


@pytest.mark.parametrize("algo", ["reil", "reil-only-rl"])
def test_actor_every_update_is_bc_after_each_critic_step_and_alpha_q_every_second(algo):
    """`train` over one block equals the authors' sequence done by hand: critic, actor without
    Q, critic, actor with Q; the targets move after every update. Only RL has nothing to descend
    between its Q steps: the actor stays, the targets still move."""
    learner, state = learner_and_state(algo, actor_every_update=True)
    buf = memory()
    key = jax.random.PRNGKey(5)
    got, _ = learner.train(state, buf, key, 2)

    batches, noise = learner.sample(buf, key, 2)
    b0, b1 = (jax.tree.map(lambda x, i=i: x[i], batches) for i in range(2))
    s, _ = learner.update_critic(state, b0, noise[0])
    s_mid, _ = learner.update_actor(s, b0, use_q=False)
    s, _ = learner.update_critic(s_mid, b1, noise[1])
    want, _ = learner.update_actor(s, b1)
    assert_same_learner(got, want)
    assert not leaves_equal(s_mid.critic_target, state.critic_target)  # targets moved after update 1
    assert leaves_equal(s_mid.actor, state.actor) == (algo == "reil-only-rl")


def test_the_td3_schedule_moves_the_actor_and_targets_once_per_block():
    learner, state = learner_and_state()
    buf = memory()
    key = jax.random.PRNGKey(5)
    got, _ = learner.train(state, buf, key, 2)
    batches, noise = learner.sample(buf, key, 2)
    s = state
    for i in range(2):
        s, _ = learner.update_critic(s, jax.tree.map(lambda x, i=i: x[i], batches), noise[i])
    want, _ = learner.update_actor(s, jax.tree.map(lambda x: x[1], batches))
    assert_same_learner(got, want)


def test_the_single_update_path_follows_the_same_schedule():
    """`update_on` (one update at a time, `lax.cond` on the counter) against `train`'s blocks."""
    learner, state = learner_and_state(actor_every_update=True)
    buf = memory()
    key = jax.random.PRNGKey(7)
    batches, noise = learner.sample(buf, key, 4)
    s = state
    for i in range(4):
        s, _ = learner.update_on(s, jax.tree.map(lambda x, i=i: x[i], batches), noise[i])
    blocks, _ = learner.train(state, buf, key, 4)
    assert_same_learner(s, blocks, rtol=1e-5, atol=1e-6)


def test_the_sequence_learner_refuses_the_authors_readings():
    from reil.algorithms.sequence import SequenceLearner

    with pytest.raises(ValueError, match="actor_every_update"):
        SequenceLearner(make_config("reil", "nav", actor_every_update=True), obs_shape=(8,))


# ------------------------------------------------------------------ the three readings added last
def test_the_broadcast_target_has_the_gradient_of_the_authors_bxb_loss():
    """trainer.py:95, 101: `target_q = reward + discount * next_q * (1 - termination_flag)` with
    reward and flag of shape (24,) and next_q of (24, 1) is a 24x24 matrix, and
    `((q1 - target_q) ** 2).mean()` averages over it. Written out here in NumPy-style JAX, its
    gradient must equal that of our (24,) broadcast target's loss."""
    learner, state = learner_and_state(critic_target_form="broadcast")
    b = batch()
    rng = np.random.default_rng(2)
    # take-overs (agent -> supervisor), a fall, and a hand-back, so rows differ in cut and reward
    f_demo = jnp.asarray(rng.integers(0, 2, 24), jnp.float32)
    b = b._replace(f_demo=f_demo, f_demo_next=jnp.asarray(rng.integers(0, 2, 24), jnp.float32),
                   terminated=jnp.zeros(24).at[3].set(1.0), r_task=jnp.asarray(rng.uniform(0.5, 1.5, 24), jnp.float32))
    z = jnp.asarray(rng.standard_normal((24, 1)), jnp.float32)
    c = learner.config
    low, high = -1.0, 1.0
    noise = jnp.clip(c.target_noise * z, -c.target_noise_clip, c.target_noise_clip) * (high - low) / 2.0
    next_a = jnp.clip(learner.pi(state.actor_target, b.next_obs) + noise, low, high)
    next_q = jnp.min(learner.q(state.critic_target, b.next_obs, next_a), axis=0)[:, None]  # (24, 1)
    cut = jnp.maximum(b.f_demo_next - b.f_demo, 0.0)  # Omega_int
    term = jnp.maximum(cut, b.terminated)  # the authors' termination_flag: a take-over or done
    reward = (1 - cut) * b.r_task + cut * c.r_int  # (24,)
    target_q = reward + c.gamma * next_q * (1 - term)  # (24,) + (24, 1) -> (24, 24)
    assert target_q.shape == (24, 24)

    def authors_loss(critic):
        q = learner.q(critic, b.obs, b.action)[:, :, None]  # (2, 24, 1): each critic its own loss
        return jnp.sum(jnp.mean((q - target_q[None]) ** 2, axis=(1, 2)))

    ours = jax.grad(lambda cp: learner.critic_loss(cp, state, b, z)[0])(state.critic)
    theirs = jax.grad(authors_loss)(state.critic)
    jax.tree.map(lambda a, t: np.testing.assert_allclose(a, t, rtol=1e-4, atol=1e-7), ours, theirs)
    # and it is not the per-row target's gradient (rows with their own cuts differ)
    per_row = Learner(make_config("reil", "cartpole"), 4, 1)
    other = jax.grad(lambda cp: per_row.critic_loss(cp, state, b, z)[0])(state.critic)
    assert not all(np.allclose(a, o, rtol=1e-3) for a, o in zip(jax.tree.leaves(ours), jax.tree.leaves(other)))


def test_masked_supervisor_rows_average_over_the_supervised_rows_of_a_whole_memory_batch():
    """The authors' SL trainer (trainer.py:190-216): 24 rows of the whole memory, the loss
    `actor_se[demonstration_flag == 1].mean()`, and no step when no row is supervised."""
    learner, state = learner_and_state("hg-dagger", supervisor_rows="masked")
    b = batch()
    pi = learner.pi(state.actor, b.obs)
    sup = np.asarray(b.f_demo) == 1
    want = float(jnp.mean(((pi - b.action) ** 2)[sup]))
    got, _ = learner.actor_loss(state.actor, state.critic, b, use_q=False)
    np.testing.assert_allclose(float(got), want, rtol=1e-6)
    # a minibatch without a supervised row: the actor, its optimiser and the counter stay
    none = b._replace(f_demo=jnp.zeros(24))
    after, m = learner.update_actor(state, none)
    assert leaves_equal(after._replace(step=state.step), state) and float(m["actor_updated"]) == 0.0
    assert int(after.step) == int(state.step) + 1  # an update tried: the counter of `own_steps`
    after, m = learner.update_actor(state, b)
    assert not leaves_equal(after.actor, state.actor) and float(m["actor_updated"]) == 1.0
    # the minibatch comes from the whole memory (agent rows included), not from the supervisor rows
    batches, _ = learner.sample(memory(), jax.random.PRNGKey(0), 20)
    assert 0.0 < float(jnp.mean(batches.f_demo)) < 1.0
    drawn = Learner(make_config("hg-dagger", "cartpole"), 4, 1)
    batches, _ = drawn.sample(memory(), jax.random.PRNGKey(0), 20)
    assert float(jnp.mean(batches.f_demo)) == 1.0


def test_the_mean_segment_success_rule_is_the_authors_avg_agn():
    from reil.metrics.episode import cartpole_success, mean_segment_threshold

    assert mean_segment_threshold(3000) == 2900
    f = np.zeros(3000, int)
    assert cartpole_success(f[:2900], 3000, "mean_segment") and not cartpole_success(f[:2900], 3000)
    assert not cartpole_success(f[:2899], 3000, "mean_segment")
    # one take-over: two segments, so 2900 agent steps are not enough (mean 1450)
    g = np.concatenate([np.zeros(2950, int), np.ones(10, int), np.zeros(40, int)])
    assert not cartpole_success(g, 3000, "mean_segment")
    # a supervised start is no take-over (the supervisor took over at the reset, not from the agent)
    h = np.concatenate([np.ones(5, int), np.zeros(2900, int)])
    assert cartpole_success(h, 3000, "mean_segment")
    with pytest.raises(ValueError, match="unknown success rule"):
        cartpole_success(f, 3000, "longest")


def _engine_steps(config_kw, t0, f_demo0=0):
    """One engine step of the CartPole protocol at episode step `t0` (the last one when t0 = 2999)."""
    from reil.bench.cartpole import make_protocol
    from reil.protocols.cartpole import env_transition, fresh_env

    p, _ = make_protocol("reil", 50_000, config_kw)
    env = fresh_env(p, np.zeros((1, 4), np.float32))
    env = jax.tree.map(lambda x: x[0], env)._replace(t=jnp.int32(t0), f_demo=jnp.int32(f_demo0))
    a = jnp.zeros(1)
    return env_transition(p, env, a, a, jnp.zeros((2, 1), jnp.float32), jnp.zeros((4, 4), jnp.float32))


def test_a_terminal_time_limit_stores_a_terminal_row_with_the_authors_reward():
    _, row, log = _engine_steps({}, 2999)
    assert (float(row.terminated), float(row.r_task), bool(log.last)) == (0.0, 1.0, True)  # Gymnasium's truncation
    _, row, log = _engine_steps(dict(time_limit="terminal"), 2999)
    assert float(row.terminated) == 1.0 and bool(log.last) and not bool(log.terminated)  # no fall
    np.testing.assert_allclose(float(row.r_task), 1.0 - 0.95, rtol=1e-6)
    _, row, _ = _engine_steps(dict(time_limit="terminal"), 10)  # other steps are as before
    assert (float(row.terminated), float(row.r_task)) == (0.0, 1.0)


def test_the_engine_refuses_nothing_and_the_python_loop_refuses_the_protocol_switches():
    from reil.interaction.online import check_loop_config

    check_loop_config(make_config("reil", "cartpole", **{k: v for k, v in AUTHORS_CODE.items()
                                                          if k not in ("time_limit", "success_rule")}))
    with pytest.raises(ValueError, match="time_limit='terminal'.*CartPole protocol"):
        check_loop_config(make_config("reil", "cartpole", time_limit="terminal"))
