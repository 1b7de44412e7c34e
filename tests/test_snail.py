"""MimeticSNAIL (SPEC 5): channel counts, causality, receptive field, ALiBi, cache, gradients."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reil.models.snail import AttentionBlock, Inputs, MimeticSNAIL, TCBlock, init_cache

SMALL = dict(encoder="mlp", latent=8, tc_length=8, tc_filters=4, critic_hidden=8, act_dim=2)


def small_inputs(key, B=2, T=12, obs_dim=3, demo_len=5, act_dim=2, with_action=True):
    k1, k2, k3 = jax.random.split(key, 3)
    t = np.concatenate([np.arange(1, demo_len + 1), np.arange(1, T - demo_len + 1)]).astype(np.float32)
    return Inputs(
        obs=jax.random.normal(k1, (B, T, obs_dim)),
        f_demo_prev=(jnp.arange(T) < demo_len).astype(jnp.float32)[None].repeat(B, 0),
        t=jnp.asarray(t)[None].repeat(B, 0),
        prev_action=0.1 * jax.random.normal(k2, (B, T, act_dim)),
        action=0.1 * jax.random.normal(k3, (B, T, act_dim)) if with_action else None,
    )


def fast_params(module, *args, seed=0, method=None):
    """Parameters of the right shapes drawn on the host (uniform +-1/sqrt(fan_in)).

    `module.init` compiles one random kernel per parameter shape, which costs seconds per test
    on a loaded 2-core machine; the behaviours tested here hold for any parameter values.
    """
    shapes = jax.eval_shape(lambda: module.init(jax.random.PRNGKey(0), *args, method=method))
    rng = np.random.default_rng(seed)

    def draw(path, leaf):
        if jax.tree_util.keystr(path).endswith("['m_raw']"):
            return jnp.asarray(np.log(np.expm1(0.1)), jnp.float32)
        fan_in = int(np.prod(leaf.shape[:-1])) if len(leaf.shape) >= 2 else 16
        b = 1.0 / np.sqrt(fan_in)
        return jnp.asarray(rng.uniform(-b, b, leaf.shape), jnp.float32)

    return jax.tree_util.tree_map_with_path(draw, shapes)


_MADE = {}


def make(head="actor", **kw):
    key = (head, tuple(sorted(kw.items())))
    if key not in _MADE:
        model = MimeticSNAIL(head=head, **{**SMALL, **kw})
        inp = small_inputs(jax.random.PRNGKey(0))
        _MADE[key] = (model, fast_params(model, inp), inp)
    return _MADE[key]


def test_channel_counts_follow_spec_101_311_327_537():
    model = MimeticSNAIL()
    inp = Inputs(obs=jnp.zeros((1, 3, 30, 40, 3)), f_demo_prev=jnp.zeros((1, 3)), t=jnp.ones((1, 3)))
    params = fast_params(model, inp)
    stages = model.apply(params, inp, method=MimeticSNAIL.stages)
    assert {k: v.shape[-1] for k, v in stages.items()} == {"input": 101, "tc1": 311, "attention": 327, "tc2": 537}
    enc = params["params"]["enc"]
    assert enc["TorchDense_0"]["kernel"].shape == (1536, 100)  # 6 x 8 x 32 after the two stride-2 convs
    assert len(params["params"]["tc1"]) == 7 == math.ceil(math.log2(75))
    a, tf_logit = model.apply(params, inp)
    assert a.shape == (1, 3, 2) and tf_logit.shape == (1, 3)


def test_actor_output_within_bounds_and_critic_is_per_frame():
    model, params, inp = make(low=(-0.1, -0.4), high=(0.1, 0.4))
    big = inp._replace(obs=100.0 * inp.obs)
    a, tf_logit = model.apply(params, big)
    assert a.shape == (2, 12, 2) and tf_logit.shape == (2, 12)
    assert np.all(np.abs(a[..., 0]) <= 0.1) and np.all(np.abs(a[..., 1]) <= 0.4)
    critic, cparams, _ = make("critic")
    assert critic.apply(cparams, inp).shape == (2, 12)


@pytest.mark.parametrize("head", ["actor", "critic"])
def test_perturbing_a_frame_changes_no_earlier_output(head):
    model, params, inp = make(head, prev_action=True)
    k = 7
    bumped = inp._replace(obs=inp.obs.at[:, k].add(1.0), prev_action=inp.prev_action.at[:, k].add(0.5),
                          f_demo_prev=inp.f_demo_prev.at[:, k].set(1.0 - inp.f_demo_prev[:, k]),
                          action=inp.action.at[:, k].add(0.5))
    out0, out1 = (jax.tree.leaves(model.apply(params, x)) for x in (inp, bumped))
    for o0, o1 in zip(out0, out1):
        np.testing.assert_array_equal(o0[:, :k], o1[:, :k])
        assert np.any(o0[:, k:] != o1[:, k:])


def test_gradient_of_an_output_wrt_later_frames_is_zero():
    model, params, inp = make(prev_action=True)
    for i in (0, 4, 9):
        g = jax.grad(lambda obs: jnp.sum(model.apply(params, inp._replace(obs=obs))[0][:, i]))(inp.obs)
        per_frame = np.abs(np.asarray(g)).sum(axis=(0, 2))
        assert np.all(per_frame[i + 1:] == 0.0)
        assert per_frame[i] > 0 and (i == 0 or per_frame[:i].min() > 0)


def test_tcblock_receptive_field_covers_every_lag_below_128():
    blk = TCBlock(in_features=2, length=75, filters=2)
    T = 140
    x = jax.random.normal(jax.random.PRNGKey(0), (1, T, 2))
    params = fast_params(blk, x)
    g = jax.grad(lambda x: jnp.sum(blk.apply(params, x)[0, -1, 2:]))(x)
    lag_grad = np.abs(np.asarray(g[0])).sum(-1)[::-1]  # index = lag
    assert np.all(lag_grad[:128] > 0), np.nonzero(lag_grad[:128] == 0)
    assert np.all(lag_grad[128:] == 0)


# --------------------------------------------------------------------------- ALiBi
def attn_setup(slope, B=2, T=9, C=5):
    blk = AttentionBlock(in_features=C, slope_init=0.5)
    x = jax.random.normal(jax.random.PRNGKey(3), (B, T, C))
    t = jnp.asarray(np.concatenate([np.arange(1, 5), np.arange(1, T - 3)]), jnp.float32)[None].repeat(B, 0)
    params = fast_params(blk, x, t, seed=4)
    raw = float(np.log(np.expm1(slope))) if slope > 1e-6 else -40.0
    params["params"]["m_raw"] = jnp.asarray(raw, jnp.float32)
    return blk, params, x, t


def reference_attention(params, x, t, slope):
    """Double loop over query i and key j, straight from SPEC 5."""
    p = jax.tree.map(np.asarray, params["params"])
    lin = lambda name, v: v @ p[name]["kernel"] + p[name]["bias"]  # noqa: E731
    x, t = np.asarray(x, np.float64), np.asarray(t, np.float64)
    B, T, _ = x.shape
    out = np.zeros((B, T, p["value"]["kernel"].shape[1]))
    for b in range(B):
        q, k, v = lin("query", x[b]), lin("key", x[b]), lin("value", x[b])
        for i in range(T):
            logits = np.array([q[i] @ k[j] / 4.0 - slope * abs(t[b, i] - t[b, j]) for j in range(i + 1)])
            w = np.exp(logits - logits.max())
            w /= w.sum()
            out[b, i] = sum(w[j] * v[j] for j in range(i + 1))
    return np.concatenate([x, out], axis=-1)


def test_alibi_agrees_with_double_loop_reference_on_restarting_time_index():
    blk, params, x, t = attn_setup(0.5)
    np.testing.assert_allclose(blk.apply(params, x, t), reference_attention(params, x, t, 0.5), rtol=1e-5, atol=1e-5)


def test_alibi_slope_near_zero_equals_plain_causal_attention():
    blk, params, x, t = attn_setup(0.0)
    assert 0.0 < float(blk.apply(params, method=lambda m: m.slope)) < 1e-12
    np.testing.assert_allclose(blk.apply(params, x, t), reference_attention(params, x, t, 0.0), rtol=1e-5, atol=1e-5)


def test_alibi_is_invariant_to_shifting_every_time_index():
    blk, params, x, t = attn_setup(0.7)
    np.testing.assert_allclose(blk.apply(params, x, t), blk.apply(params, x, t + 37.0), rtol=1e-5, atol=1e-5)


def test_alibi_slope_stays_positive_under_an_optimiser_pushing_it_down():
    import optax

    blk, params, x, t = attn_setup(0.1)
    opt = optax.adam(0.5)
    state = opt.init(params)
    slope = lambda p: blk.apply(p, method=lambda m: m.slope)  # noqa: E731
    for _ in range(60):
        g = jax.grad(slope)(params)
        upd, state = opt.update(g, state)
        params = optax.apply_updates(params, upd)
    s = float(slope(params))
    assert 0.0 < s < 1e-3


# --------------------------------------------------------------------------- cache
@pytest.mark.parametrize("head", ["actor", "critic"])
def test_cached_steps_equal_full_pass_across_resets(head):
    model, params, _ = make(head, prev_action=True)
    step = jax.jit(lambda p, i, c: model.apply(p, i, c, method=MimeticSNAIL.step))
    for seed, (T, demo_len) in enumerate([(18, 7), (18, 0), (18, 11)]):  # a fresh cache per sequence
        inp = small_inputs(jax.random.PRNGKey(10 + seed), T=T, demo_len=demo_len)
        full = jax.tree.leaves(model.apply(params, inp))
        cache = init_cache(model, 2, capacity=24)
        steps = []
        for i in range(T):
            out, cache = step(params, jax.tree.map(lambda a: a[:, i], inp), cache)
            steps.append(jax.tree.leaves(out))
        for j, f in enumerate(full):
            np.testing.assert_allclose(np.stack([s[j] for s in steps], 1), f, rtol=1e-5, atol=1e-5)


# --------------------------------------------------------------------------- gradients, batch
@pytest.mark.parametrize("head,encoder", [("actor", "cnn"), ("critic", "mlp")])
def test_every_parameter_gets_a_finite_nonzero_gradient(head, encoder):
    model = MimeticSNAIL(head=head, encoder=encoder, latent=8, tc_length=4, tc_filters=4, critic_hidden=8,
                         prev_action=True)
    base = small_inputs(jax.random.PRNGKey(5), T=10, demo_len=4)
    if encoder == "cnn":
        base = base._replace(obs=jax.random.uniform(jax.random.PRNGKey(6), (2, 10, 12, 12, 3)))
    inp = base
    params = fast_params(model, inp, seed=7)

    def loss(p):
        return sum(jnp.sum(jnp.sin(o)) for o in jax.tree.leaves(model.apply(p, inp)))

    grads = jax.grad(loss)(params)
    flat = jax.tree_util.tree_flatten_with_path(grads)[0]
    for path, g in flat:
        g = np.asarray(g)
        assert np.all(np.isfinite(g)), path
        assert np.any(g != 0.0), jax.tree_util.keystr(path)


def test_batch_elements_do_not_affect_each_other():
    model, params, inp = make("critic", prev_action=True)
    bumped = jax.tree.map(lambda a: a.at[1].add(1.0), inp)
    out0, out1 = model.apply(params, inp), model.apply(params, bumped)
    np.testing.assert_array_equal(out0[0], out1[0])
    assert np.any(out0[1] != out1[1])
    single = model.apply(params, jax.tree.map(lambda a: a[:1], inp))
    np.testing.assert_allclose(single[0], out0[0], rtol=1e-5, atol=1e-6)  # another shape: another program
