"""MimeticSNAIL speed: one cached inference step at a given context, and one training update.

`step_latency_ms`: the jitted cached step of the real actor (30x40 RGB, L=75) at a context of
`--context` frames already in the cache (median over repeats, after warm-up, with
`block_until_ready`); `policy_act_ms`: the same through `SequencePolicy.act` (host transfers
included). `train_frames_per_s`: frames (batch x sequence length) per second through one TD3
update - a critic update of both critics followed by an actor update with Polyak averaging.
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from reil.algorithms.config import make_config

OBS_SHAPE = (30, 40, 3)


def add_arguments(p) -> None:
    p.add_argument("--context", type=int, default=150, help="frames in the cache when the step is timed")
    p.add_argument("--capacity", type=int, default=256, help="cache capacity (frames)")
    p.add_argument("--batch", type=int, default=8, help="sequences per training update")
    p.add_argument("--seq-len", type=int, default=96, help="padded sequence length (demo + episode + 1)")
    p.add_argument("--repeats", type=int, default=200, help="timed inference steps")
    p.add_argument("--train-repeats", type=int, default=3, help="timed training updates")
    p.add_argument("--seed", type=int, default=0)


def _median_ms(fn, repeats: int) -> float:
    import jax

    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def run(args) -> dict:
    # JAX and the model only here: `reil --help` builds every benchmark's parser and stays quick
    import jax
    import jax.numpy as jnp

    from reil.algorithms.sequence import SeqBatch, SequenceLearner, SequencePolicy
    from reil.models.snail import Inputs

    rng = np.random.default_rng(args.seed)
    learner = SequenceLearner(make_config("reil", "nav", batch_size=args.batch), obs_shape=OBS_SHAPE)
    state = jax.jit(learner.init)(jax.random.PRNGKey(args.seed))

    # ---- inference: fill the cache to `context` frames, then time steps from that cache
    policy = SequencePolicy(learner.actor_net, state.actor, capacity=args.capacity)
    frames = rng.integers(0, 256, (args.context + 1,) + OBS_SHAPE, dtype=np.uint8)
    half = args.context // 2
    policy.reset(dict(obs=frames[:half], action=np.zeros((half, 2), np.float32)))
    for i in range(half, args.context):
        policy.act(frames[i], 0.0)
    cache = policy.cache
    step = policy._step
    inp = Inputs(obs=jnp.asarray(frames[-1:]), f_demo_prev=jnp.zeros((1,)), t=jnp.asarray([args.context - half + 1.0]))
    for _ in range(5):
        jax.block_until_ready(step(state.actor, inp, cache))
    step_ms = _median_ms(lambda: step(state.actor, inp, cache), args.repeats)

    def act_once():
        policy.cache, policy.n_frames, policy.t = cache, args.context, args.context - half
        return policy.act(frames[-1], 0.0)

    act_ms = _median_ms(act_once, max(args.repeats // 4, 10))

    # ---- training: one TD3 update (both critics, then the actor) on a batch of sequences
    B, T = args.batch, args.seq_len
    demo_len, ep_len = (T - 1) // 2, T - 1 - (T - 1) // 2
    batch = SeqBatch(
        obs=jnp.asarray(rng.integers(0, 256, (B, T) + OBS_SHAPE, dtype=np.uint8)),
        action=jnp.asarray(rng.uniform(-0.1, 0.1, (B, T, 2)), jnp.float32),
        r_task=jnp.ones((B, T)), terminated=jnp.zeros((B, T)),
        f_demo=jnp.asarray(rng.integers(0, 2, (B, T)), jnp.float32), f_s=jnp.zeros((B, T)),
        demo_len=jnp.full((B,), demo_len, jnp.int32), ep_len=jnp.full((B,), ep_len, jnp.int32),
    )

    @jax.jit
    def update(st, key):
        st, cm = learner.update_critic(st, batch, key)
        st, am = learner.update_actor(st, batch)
        return st, {**cm, **am}

    key = jax.random.PRNGKey(1)
    t0 = time.perf_counter()
    jax.block_until_ready(update(state, key))
    compile_s = time.perf_counter() - t0
    train_ms = _median_ms(lambda: update(state, key), args.train_repeats)
    return {
        "step_latency_ms": round(step_ms, 4),
        "policy_act_ms": round(act_ms, 4),
        "context": args.context,
        "train_update_ms": round(train_ms, 2),
        "train_frames_per_s": round(B * T / (train_ms / 1e3), 1),
        "train_episode_frames_per_s": round(B * ep_len / (train_ms / 1e3), 1),
        "train_batch": B,
        "train_seq_len": T,
        "train_compile_s": round(compile_s, 2),
        "device": str(jax.devices()[0].platform),
    }
