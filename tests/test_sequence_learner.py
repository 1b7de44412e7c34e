"""ReIL on sequences: per-frame flags and targets, masking, the epoch schedule, the acting policy,
and a learning check where the demonstration is what tells the task apart."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reil.algorithms.config import make_config
from reil.algorithms.sequence import (
    SequenceLearner, SequencePolicy, epoch_updates, frame_targets, model_inputs, pack_sequence, segment_masks,
    sequence_memory_add, sequence_memory_init, stack_sequences,
)

GAMMA = 0.95
SEQ_LEN = 10


@pytest.fixture(scope="module")
def learner():
    config = make_config("reil", "nav", batch_size=4, target_noise=0.0)
    return SequenceLearner(config, obs_shape=(3,), act_dim=2, latent=8, tc_length=4, tc_filters=4,
                           critic_hidden=8, prev_action=True, chunk_blocks=2)


@pytest.fixture(scope="module")
def state(learner):
    return jax.jit(learner.init)(jax.random.PRNGKey(0))


def hand_built(terminated_end: bool, seed=0):
    """Demo of 2 frames; episode of 6 with a take-over at frame 2 and a hand-back at frame 4."""
    rng = np.random.default_rng(seed)
    demo = dict(obs=rng.normal(size=(2, 3)), action=rng.uniform(-0.1, 0.1, (2, 2)))
    T = 6
    r_task = np.ones(T, np.float32)
    term = np.zeros(T, np.float32)
    if terminated_end:
        r_task[-1], term[-1] = 2.0 / (1.0 - GAMMA), 1.0
    ep = dict(obs=rng.normal(size=(T + 1, 3)), action=rng.uniform(-0.1, 0.1, (T, 2)), r_task=r_task,
              terminated=term, f_demo=np.array([0, 0, 1, 1, 0, 0], np.float32), f_s=term.copy())
    return pack_sequence(demo, ep, SEQ_LEN)


def batch_of(*seqs):
    return jax.tree.map(jnp.asarray, stack_sequences(list(seqs)))


def assert_leaves_close(got, want, rtol, atol):
    """Two different computations of the same pytree (cut and uncut, fused differently) agree to
    rounding: float32 sums taken in another order differ by a few steps of the largest term, so
    each leaf's tolerance scales with its largest entry (a gradient that cancels to near zero has
    no meaningful relative error), and with a floor for leaves that are all near zero."""
    for x, y in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        x, y = np.asarray(x), np.asarray(y)
        np.testing.assert_allclose(x, y, rtol=rtol, atol=atol + rtol * float(np.abs(y).max(initial=0.0)))


def test_pack_sequence_puts_demo_then_episode_then_bootstrap_frame():
    seq = hand_built(False)
    assert (int(seq.demo_len), int(seq.ep_len)) == (2, 6)
    np.testing.assert_array_equal(seq.f_demo, [1, 1, 0, 0, 1, 1, 0, 0, 0, 0])
    assert np.any(seq.obs[8] != 0) and np.all(seq.obs[9] == 0)  # s_{T+1} after the episode, then padding
    with pytest.raises(ValueError):
        pack_sequence(None, dict(obs=np.zeros((10, 3)), action=np.zeros((10, 2)), r_task=np.zeros(10),
                                 terminated=np.zeros(10), f_demo=np.zeros(10)), SEQ_LEN)


def test_f_demo_next_shifts_within_episode_and_repeats_on_the_last_frame(learner):
    ft = frame_targets(batch_of(hand_built(False)), learner.config)
    ep = slice(2, 8)
    np.testing.assert_array_equal(ft.ep_mask[0], [0, 0, 1, 1, 1, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(ft.f_demo_next[0, ep], [0, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(ft.flags.omega_int[0, ep], [0, 1, 0, 0, 0, 0])  # hand-back is no cut
    inp = model_inputs(batch_of(hand_built(False)), prev_action=True)
    np.testing.assert_array_equal(inp.t[0, :8], [1, 2, 1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(inp.f_demo_prev[0, :8], [1, 1, 0, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(inp.prev_action[0, 2], [0, 0])  # the episode does not inherit the demo's action


@pytest.mark.parametrize("terminated_end", [False, True])
def test_target_is_exactly_r_int_without_bootstrap_at_takeover(learner, state, terminated_end):
    batch = batch_of(hand_built(terminated_end))
    y, ft = learner.critic_targets(state, batch, jax.random.PRNGKey(1))
    c = learner.config
    a_next, _ = learner.pi(state.actor_target, model_inputs(batch, True))
    q_next = np.asarray(jnp.min(learner.q(state.critic_target, model_inputs(batch, True), a_next), axis=0))[0]
    y = np.asarray(y)[0]
    assert np.all(q_next[3:9] != 0)
    assert y[3] == c.r_int == 0.0  # frame 1 of the episode: the agent's last step before the take-over
    for i in (2, 4, 5, 6):  # agent, supervisor, the hand-back step, agent: all bootstrap
        np.testing.assert_allclose(y[i], 1.0 + GAMMA * q_next[i + 1], rtol=1e-6)
    if terminated_end:
        assert y[7] == np.float32(2.0 / (1.0 - GAMMA))  # task end: no bootstrap
    else:  # time-limit truncation bootstraps from s_{T+1}, the frame after the episode
        np.testing.assert_allclose(y[7], 1.0 + GAMMA * q_next[8], rtol=1e-6)


def test_demonstration_and_padding_frames_get_no_loss(learner, state):
    batch = batch_of(hand_built(False), hand_built(True, seed=1))
    key = jax.random.PRNGKey(2)

    def losses(b):
        return (learner.critic_loss(state.critic, state, b, key)[0],
                learner.actor_loss(state.actor, state.critic, b, True)[0])

    base = losses(batch)
    # Labels outside the episode: all demo rewards/terminations/f_s, the demo's last action (the
    # episode starts from a zero previous action, so it is no input) and everything in the padding.
    outside = jnp.asarray([1, 1, 0, 0, 0, 0, 0, 0, 1, 1], jnp.float32)[None]
    moved = batch._replace(r_task=batch.r_task + 5.0 * outside, terminated=batch.terminated + outside,
                           f_s=jnp.where(outside > 0, 1.0 - batch.f_s, batch.f_s),
                           action=batch.action.at[:, 1].add(0.05).at[:, 8:].add(0.05))
    np.testing.assert_allclose(losses(moved), base, rtol=1e-6)
    inside = batch._replace(r_task=batch.r_task.at[:, 4].add(5.0), f_s=batch.f_s.at[:, 4].set(1.0))
    assert all(a != b for a, b in zip(losses(inside), base))


def test_epoch_schedule_scales_with_stored_episodes():
    c = make_config("reil", "nav")  # 10 epochs per episode, batch 32
    assert [epoch_updates(n, c) for n in (0, 1, 32, 33, 100)] == [0, 10, 10, 20, 40]
    assert epoch_updates(50, make_config("reil", "cartpole")) == 0  # step-based schedule instead


def test_training_runs_whole_chunks_without_recompiling_per_episode(learner, state):
    mem = sequence_memory_init(8, SEQ_LEN, (3,), 2)
    for i in range(3):
        mem = sequence_memory_add(mem, jax.tree.map(jnp.asarray, hand_built(i % 2 == 0, seed=i)))
    cache_before = SequenceLearner._train_chunk_whole._cache_size()
    st, total = state, 0
    for n_episodes in (1, 3, 5):
        st, metrics = learner.train_epochs(st, mem, jax.random.PRNGKey(n_episodes), n_episodes)
        total += learner.n_chunks(epoch_updates(n_episodes, learner.config)) * learner.chunk_blocks * 2
    assert SequenceLearner._train_chunk_whole._cache_size() == cache_before + 1
    # 10 epochs x ceil(n / batch 4) updates, rounded up to chunks of 2 blocks x 2 critic updates
    assert int(st.step) == total == 12 + 12 + 20
    assert all(np.isfinite(float(v)) for v in metrics.values())
    leaf = lambda p: np.asarray(jax.tree.leaves(p)[0])  # noqa: E731
    assert not np.allclose(leaf(st.actor), leaf(state.actor))
    assert not np.allclose(leaf(st.critic_target), leaf(state.critic_target))
    assert not np.allclose(leaf(st.critic_target), leaf(st.critic))  # Polyak, not a copy


def test_acting_policy_equals_full_pass_across_resets(learner, state):
    policy = SequencePolicy(learner.actor_net, state.actor, capacity=16)
    for seed in (3, 4):
        seq = hand_built(seed == 3, seed=seed)
        demo = dict(obs=seq.obs[:2], action=seq.action[:2], f_demo=seq.f_demo[:2])
        if seed == 4:
            demo = dict(obs=seq.obs[:1], action=seq.action[:1])  # a different demo length after the reset
            seq = pack_sequence(demo, dict(obs=seq.obs[2:9], action=seq.action[2:8], r_task=seq.r_task[2:8],
                                           terminated=seq.terminated[2:8], f_demo=seq.f_demo[2:8]), SEQ_LEN)
        d = int(seq.demo_len)
        a_full, tf_full = learner.pi(state.actor, model_inputs(batch_of(seq), True))
        policy.reset(demo)
        for i in range(int(seq.ep_len)):
            f_prev = seq.f_demo[d + i - 1] if i else 0.0
            a, p_tf = policy.act(seq.obs[d + i], f_prev, prev_action=seq.action[d + i - 1] if i else None)
            np.testing.assert_allclose(a, a_full[0, d + i], rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(p_tf, jax.nn.sigmoid(tf_full[0, d + i]), rtol=1e-5, atol=1e-6)


def test_value_is_the_smaller_critic_at_the_actors_action_and_reads_no_later_frame(learner, state):
    """The take-over predictor's `min_i Q_i(s_t, pi(s_t))`: later frames (observations, flags,
    actions) changed from frame 5 on leave frames 0-4 as they were."""
    seq = hand_built(True)
    batch = batch_of(seq, hand_built(False, seed=1))
    inp = model_inputs(batch, True)
    v = np.asarray(learner.value(state, inp))
    a, _ = learner.pi(state.actor, inp)
    q_at_pi = np.min(np.asarray(learner.q(state.critic, inp, a)), axis=0)
    np.testing.assert_allclose(v, q_at_pi, rtol=1e-5, atol=1e-7)
    rng = np.random.default_rng(9)
    later = seq._replace(obs=np.concatenate([seq.obs[:5], rng.normal(size=seq.obs[5:].shape)]),
                         action=np.concatenate([seq.action[:5], rng.uniform(-0.1, 0.1, seq.action[5:].shape)]),
                         f_demo=np.concatenate([seq.f_demo[:5], 1.0 - seq.f_demo[5:]]).astype(np.float32))
    v2 = np.asarray(learner.value(state, model_inputs(batch_of(later), True)))
    np.testing.assert_allclose(v2[0, :5], v[0, :5], rtol=1e-5)
    assert not np.allclose(v2[0, 5:8], v[0, 5:8], rtol=1e-3)  # the change does reach the later frames


# --------------------------------------------------------------------------- learning check
def two_way_task(rng, n, with_demo):
    """The supervisor wants `a = 0.5 s`, `s = +-1` drawn per episode; episode frames are noise.

    Only the demonstration (frames whose first feature has the sign of `s`) reveals `s`.
    """
    seqs, labels = [], []
    for _ in range(n):
        s = rng.choice([-1.0, 1.0])
        demo = dict(obs=np.stack([s * 0.5 + 0.1 * rng.normal(size=4), rng.normal(size=4)], -1),
                    action=np.full((4, 1), 0.5 * s)) if with_demo else None
        T = 6
        ep = dict(obs=rng.normal(size=(T, 2)) * [0.5, 1.0], action=np.full((T, 1), 0.5 * s),
                  r_task=np.ones(T), terminated=np.eye(T)[-1], f_demo=np.ones(T), f_s=np.eye(T)[-1])
        seqs.append(pack_sequence(demo, ep, 12))
        labels.append(0.5 * s)
    return jax.tree.map(jnp.asarray, stack_sequences(seqs)), np.asarray(labels)


def test_updates_over_minibatches_cut_after_their_longest_sequence_equal_the_uncut_updates():
    # The padding after a sequence's bootstrap frame must change nothing: two 9-frame sequences
    # in 24-frame slots are cut to 12 frames (length_buckets=4: cuts 6, 12, 18, 24).
    import dataclasses

    from reil.algorithms.sequence import cut_sequences, sequence_memory_sample

    config = make_config("reil", "nav", batch_size=4)  # with TD3's target noise, drawn per frame
    lrn = SequenceLearner(config, obs_shape=(3,), act_dim=2, latent=8, tc_length=4, tc_filters=4,
                          critic_hidden=8, prev_action=True, chunk_blocks=1, length_buckets=4)
    assert lrn.length_cuts(24) == (6, 12, 18, 24) and dataclasses.replace(lrn, length_buckets=1).length_cuts(24) == (24,)
    st = jax.jit(lrn.init)(jax.random.PRNGKey(0))
    mem = sequence_memory_init(4, 24, (3,), 2)
    for q in (hand_built(True, seed=0), hand_built(False, seed=1)):
        pad = lambda x: np.concatenate([x, np.zeros((24 - SEQ_LEN,) + x.shape[1:], x.dtype)])  # noqa: E731
        mem = sequence_memory_add(mem, jax.tree.map(jnp.asarray, q._replace(
            **{k: pad(getattr(q, k)) for k in ("obs", "action", "r_task", "terminated", "f_demo", "f_s")})))
    # the maths: both losses and their gradients are the same on the cut batch
    batch = sequence_memory_sample(mem, jax.random.PRNGKey(1), 4)
    key = jax.random.PRNGKey(2)
    for grad_of in (lambda b: jax.grad(lrn.critic_loss, has_aux=True)(st.critic, st, b, key),
                    lambda b: jax.grad(lrn.actor_loss, has_aux=True)(st.actor, st.critic, b, True)):
        grad_of = jax.jit(grad_of)  # compiled: faster than op-by-op dispatch of this model
        (g_whole, m_whole), (g_cut, m_cut) = grad_of(batch), grad_of(cut_sequences(batch, 12))
        assert_leaves_close(g_cut, g_whole, rtol=1e-4, atol=1e-7)
        for k in m_whole:  # the critic loss is about 265: 1e-6 is below one float32 step there
            np.testing.assert_allclose(float(m_cut[k]), float(m_whole[k]), rtol=1e-5, atol=1e-6, err_msg=k)
    # the plumbing: the chunk draws train_block's minibatches (uncut, the two paths agree) and
    # cuts them to 12 frames
    plan, length = lrn.plan_chunk(mem, jax.random.PRNGKey(5))
    assert length == 12 and len(plan) == 1 and len(plan[0][0]) == 2  # one block: 2 critic updates, 1 actor
    uncut, _ = lrn._train_chunk_cut(st, mem, plan, 24)
    whole, _ = lrn._train_chunk_whole(st, mem, jax.random.PRNGKey(5))
    assert int(uncut.step) == int(whole.step) == 2
    assert_leaves_close(uncut, whole, rtol=1e-5, atol=1e-6)


def test_demonstration_lets_the_model_imitate_what_the_task_wants():
    config = make_config("hg-dagger", "nav", batch_size=16, actor_lr=3e-3, actor_weight_decay=0.0)
    lrn = SequenceLearner(config, obs_shape=(2,), act_dim=1, low=(-1.0,), high=(1.0,), latent=16, tc_length=4,
                          tc_filters=8, chunk_blocks=10)  # small chunks: the unrolled chunk compiles fast
    errors = {}
    for with_demo in (True, False):
        rng = np.random.default_rng(0)
        train, _ = two_way_task(rng, 64, with_demo)
        mem = sequence_memory_init(64, 12, (2,), 1)
        mem = mem._replace(data=train, size=jnp.asarray(64, jnp.int32))
        st = jax.jit(lrn.init)(jax.random.PRNGKey(0))
        for k in jax.random.split(jax.random.PRNGKey(1), 30):  # 300 updates
            st, _ = lrn.train_chunk(st, mem, k)
        test, _ = two_way_task(rng, 64, with_demo)
        a, _ = lrn.pi(st.actor, model_inputs(test, False))
        _, m = segment_masks(test.demo_len, test.ep_len, 12)
        errors[with_demo] = float(jnp.sum(m * (a[..., 0] - test.action[..., 0]) ** 2) / jnp.sum(m))
    assert errors[False] > 0.2  # without the demonstration the best guess is a = 0 (MSE 0.25)
    assert errors[True] < 0.05, errors


# ---------------------------------------------------------------------- the authors' navigation code (issue 25)
def authors_variant(learner, **kw):
    """The module's learner with some of the authors' options (the same parameter shapes)."""
    import dataclasses

    return dataclasses.replace(learner, **kw)


@pytest.mark.parametrize("bc_form", ["squared", "euclidean"])
def test_bc_term_is_the_weighted_distance_written_out_by_hand(learner, state, bc_form):
    lrn = authors_variant(learner, bc_form=bc_form)
    batch = batch_of(hand_built(False), hand_built(True, seed=1))
    _, m = lrn.actor_loss(state.actor, state.critic, batch, False)
    a, _ = lrn.pi(state.actor, model_inputs(batch, True))
    a, a_sup, f_demo = np.asarray(a, np.float64), np.asarray(batch.action, np.float64), np.asarray(batch.f_demo)
    total, n = 0.0, 0
    for b in range(2):
        for t in range(2, 8):  # the episode's frames, after the 2-frame demonstration
            d2 = sum((a[b, t, i] - a_sup[b, t, i]) ** 2 for i in range(2))
            w = 1.0 if f_demo[b, t] == 1 else learner.config.beta
            total += w * (d2 if bc_form == "squared" else math.sqrt(d2))
            n += 1
    np.testing.assert_allclose(float(m["losses/bc"]), total / n, rtol=1e-5)


@pytest.mark.slow
def test_euclidean_bc_has_a_finite_gradient_where_the_actor_matches_its_label(learner, state):
    lrn = authors_variant(learner, bc_form="euclidean")
    batch = batch_of(hand_built(False))
    a, _ = lrn.pi(state.actor, model_inputs(batch, True))
    batch = batch._replace(action=a)  # every frame's error exactly 0: sqrt's gradient there is 0/0
    grads = jax.grad(lambda p: lrn.actor_loss(p, state.critic, batch, False)[0])(state.actor)
    assert all(np.isfinite(np.asarray(g)).all() for g in jax.tree.leaves(grads))


def test_scaled_critic_action_multiplies_dq_da_by_10_for_v_and_2_5_for_omega(learner, state):
    batch = batch_of(hand_built(False))
    inp = model_inputs(batch, True)
    half = (np.asarray(learner.high) - np.asarray(learner.low)) / 2.0
    np.testing.assert_allclose(1.0 / half, [10.0, 2.5])
    raw = authors_variant(learner, critic_action="raw")
    a = jnp.asarray(np.random.default_rng(3).uniform(-0.1, 0.1, batch.action.shape), jnp.float32)

    def dq_da(lrn, a_):
        return np.asarray(jax.grad(lambda x: jnp.sum(lrn.q(state.critic, inp, x)[0]))(a_))

    # the same weights: the scaled critic at `a` is the raw one at `a / half` (symmetric bounds)
    np.testing.assert_allclose(learner.q(state.critic, inp, a), raw.q(state.critic, inp, a / half), rtol=1e-5)
    np.testing.assert_allclose(dq_da(learner, a), dq_da(raw, a / half) * np.array([10.0, 2.5]), rtol=1e-4, atol=1e-7)


def test_actor_metrics_carry_the_q_and_bc_parts_gradient_norms_with_respect_to_the_actions(learner, state):
    batch = batch_of(hand_built(False), hand_built(True, seed=1))
    inp = model_inputs(batch, True)
    _, m = learner.actor_loss(state.actor, state.critic, batch, True)
    a, _ = learner.pi(state.actor, inp)
    _, mask = segment_masks(batch.demo_len, batch.ep_len, SEQ_LEN)
    c = learner.config
    w = c.beta + (1.0 - c.beta) * batch.f_demo
    by_hand = {
        "grads/q_action": lambda x: jnp.sum(c.alpha * learner.q(state.critic, inp, x)[0] * mask) / jnp.sum(mask),
        "grads/bc_action": lambda x: jnp.sum(w * jnp.sum((x - batch.action) ** 2, -1) * mask) / jnp.sum(mask),
    }
    for name, f in by_hand.items():
        np.testing.assert_allclose(float(m[name]), float(jnp.linalg.norm(jax.grad(f)(a))), rtol=1e-5)
    norms = learner.actor_gradient_norms(state, batch)
    assert float(norms["grads/q_params"]) > 0 and float(norms["grads/bc_params"]) > 0


def stored(n: int, capacity: int = 8):
    mem = sequence_memory_init(capacity, SEQ_LEN, (3,), 2)
    for i in range(n):
        mem = sequence_memory_add(mem, hand_built(bool(i % 2), seed=i))
    return mem


def test_authors_schedule_visits_every_sequence_each_epoch_and_skips_old_ones_by_recency():
    config = make_config("reil", "nav", batch_size=1, epochs_per_episode=3)
    base = SequenceLearner(config, obs_shape=(3,), latent=8, tc_length=4, tc_filters=4, critic_hidden=8,
                           prev_action=True, schedule="authors")
    mem, key = stored(4), jax.random.PRNGKey(5)
    every = authors_variant(base, replay_decay=0.0).authors_plan(mem, key)
    assert len(every) == 3 * 4  # no decay: each epoch one minibatch per stored sequence
    for e in range(3):
        epoch = every[4 * e:4 * e + 4]
        assert sorted(int(i[0]) for i, _, _ in epoch) == [0, 1, 2, 3]
        assert [q for _, _, q in epoch] == [False, True, False, True]  # alpha Q on every 2nd visit
    # a steep decay keeps only visits never made before: the newest sequence in the first epoch
    only_new = authors_variant(base, replay_decay=50.0).authors_plan(mem, key)
    assert [int(i[0]) for i, _, _ in only_new] == [3]
    # the ring: after 6 sequences in 4 slots the newest is slot 1
    assert [int(i[0]) for i, _, _ in authors_variant(base, replay_decay=50.0).authors_plan(stored(6, 4), key)] == [1]


@pytest.mark.slow
def test_authors_visit_is_a_critic_update_then_an_actor_update_that_moves_every_target():
    config = make_config("reil", "nav", batch_size=1, epochs_per_episode=1, target_noise=0.0)
    lrn = SequenceLearner(config, obs_shape=(3,), latent=8, tc_length=4, tc_filters=4, critic_hidden=8,
                          prev_action=True, schedule="authors")
    st = jax.jit(lrn.init)(jax.random.PRNGKey(0))
    mem, key = stored(1), jax.random.PRNGKey(6)
    (idx, kn, use_q), = lrn.authors_plan(mem, key)
    assert not use_q  # the epoch's first visit: BC and f_tf only
    got, _ = lrn.train_epochs(st, mem, key, 1)
    batch = jax.tree.map(lambda a: a[jnp.asarray(idx)], mem.data)
    # the same visit written out, compiled apart from the epoch loop (eager dispatch of this model
    # took 20 s of the suite): the two are fused differently, and Adam's first step divides
    # rounding in tiny gradients by their own size, so the tolerance sits below one step
    # (lr 2e-4, 5e-4) rather than at float32 rounding
    want, _ = jax.jit(lambda s, b, k: lrn.update_actor(lrn.update_critic(s, b, k)[0], b, False))(st, batch, kn)
    assert_leaves_close(got, want, rtol=1e-5, atol=5e-5)
    assert int(got.step) == 1
    for moved, before in ((got.critic_target, st.critic_target), (got.actor_target, st.actor_target)):
        # tau = 0.005 of one small step: a change of ~1e-6, so compared exactly
        assert any(np.any(np.asarray(x) != np.asarray(y)) for x, y in zip(jax.tree.leaves(moved), jax.tree.leaves(before)))
