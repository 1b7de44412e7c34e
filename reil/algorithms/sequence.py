"""ReIL on sequences: TD3 + weighted BC + task-termination BCE with MimeticSNAIL actor and critics.

A training sample is one (demonstration, episode) pair packed into a fixed-length sequence
(`SeqBatch`): frames `[0, demo_len)` are the demonstration, `[demo_len, demo_len + ep_len)` the
episode's transitions, frame `demo_len + ep_len` the observation after the last transition (read
only to bootstrap after a time-limit truncation), the rest padding. Padding sits at the end, so
the causal model never sees it from a real frame. Losses average over the episode's frames only.

Per episode frame, from `reil.algorithms.flags` (SPEC 2): `f_demo_next` is `f_demo` shifted by
one within the episode (equal to `f_demo` on the last frame), then `Omega_*`, the reward and
`y_t = R_t + gamma (1 - Omega_mix_t) min_i Q'_i(s_{t+1}, pi'(s_{t+1}) + noise)`, where the
`t+1` values are the next frame of the same full-sequence target pass.

Same structure as `reil.algorithms.reil`: pure functions over `LearnerState`, the same
optimisers, TD3 blocks (`policy_delay` critic updates then one actor update and Polyak), and
training in fixed-size jitted chunks so the between-episode schedule never recompiles.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from reil.algorithms import flags as F
from reil.algorithms.config import AUTHORS_CODE, ReILConfig
from reil.algorithms.reil import LearnerState, actor_optimizer, actor_step, critic_optimizer, critic_step
from reil.models.snail import Inputs, MimeticSNAIL, init_cache

# `f_demo_{t-1}` on the first frame of a segment, where no previous frame exists: a
# demonstration is supervisor data throughout; an episode starts under the agent's control.
DEMO_START_F_DEMO_PREV = 1.0
EPISODE_START_F_DEMO_PREV = 0.0


class SeqBatch(NamedTuple):
    """Packed (demonstration, episode) sequences, `(B, T, ...)` per frame plus lengths `(B,)`."""

    obs: jax.Array
    action: jax.Array  # executed action (the supervisor's where f_demo = 1)
    r_task: jax.Array
    terminated: jax.Array
    f_demo: jax.Array
    f_s: jax.Array  # supervisor's task-termination signal, the target of f_tf
    demo_len: jax.Array
    ep_len: jax.Array


class FrameTargets(NamedTuple):
    f_demo_next: jax.Array
    flags: F.Flags
    reward: jax.Array
    ep_mask: jax.Array


# ---------------------------------------------------------------------- per-frame bookkeeping
def segment_masks(demo_len, ep_len, seq_len: int):
    """`(demo_mask, ep_mask)`, float `(B, T)`: the demonstration frames and the episode's transitions."""
    i = jnp.arange(seq_len)[None]
    d, e = jnp.asarray(demo_len)[:, None], jnp.asarray(ep_len)[:, None]
    return (i < d).astype(jnp.float32), ((i >= d) & (i < d + e)).astype(jnp.float32)


def time_index(demo_len, seq_len: int):
    """`[1..T_demo, 1..]`: restarts at 1 on the episode's first frame (and runs on into padding)."""
    i = jnp.arange(seq_len)[None]
    d = jnp.asarray(demo_len)[:, None]
    return jnp.where(i < d, i + 1, i - d + 1).astype(jnp.float32)


def previous_in_segment(x, demo_len, demo_start, episode_start):
    """`x_{t-1}` within each segment; the first frame of the demo / episode gets the start value."""
    seq_len = x.shape[1]
    i = jnp.arange(seq_len)[None]
    d = jnp.asarray(demo_len)[:, None]
    prev = jnp.concatenate([jnp.zeros_like(x[:, :1]), x[:, :-1]], axis=1)
    extra = (1,) * (x.ndim - 2)
    is_demo_start = ((i == 0) & (d > 0)).reshape(-1, seq_len, *extra)
    is_ep_start = (i == d).reshape(-1, seq_len, *extra)
    prev = jnp.where(is_demo_start, demo_start, prev)
    return jnp.where(is_ep_start, episode_start, prev)


def model_inputs(batch: SeqBatch, prev_action: bool) -> Inputs:
    """The model's per-frame inputs for a packed batch (no critic query action)."""
    f_prev = previous_in_segment(batch.f_demo, batch.demo_len, DEMO_START_F_DEMO_PREV, EPISODE_START_F_DEMO_PREV)
    a_prev = previous_in_segment(batch.action, batch.demo_len, 0.0, 0.0) if prev_action else None
    return Inputs(obs=batch.obs, f_demo_prev=f_prev, t=time_index(batch.demo_len, batch.f_demo.shape[1]),
                  prev_action=a_prev)


def frame_targets(batch: SeqBatch, c: ReILConfig) -> FrameTargets:
    """Flags and reward per frame (meaningful on episode frames; `ep_mask` says which)."""
    f_demo = batch.f_demo
    seq_len = f_demo.shape[1]
    _, ep_mask = segment_masks(batch.demo_len, batch.ep_len, seq_len)
    last = jnp.arange(seq_len)[None] == (batch.demo_len + batch.ep_len - 1)[:, None]
    shifted = jnp.concatenate([f_demo[:, 1:], f_demo[:, -1:]], axis=1)
    f_demo_next = jnp.where(last, f_demo, shifted)
    flags = F.compute_flags(f_demo, f_demo_next, batch.terminated, use_omega_int=c.use_omega_int)
    rew = F.reward(batch.r_task, f_demo, flags, kind=c.reward, r_int=c.r_int)
    return FrameTargets(f_demo_next, flags, rew, ep_mask)


def masked_mean(x, mask):
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def epoch_updates(n_episodes: int, c: ReILConfig) -> int:
    """Critic updates after an episode: `epochs_per_episode` passes over the stored episodes.

    One pass is `ceil(n_episodes / batch_size)` minibatches of whole sequences (SPEC 4: 10
    epochs per episode), so the work after each episode grows with the memory.
    """
    if n_episodes <= 0 or c.epochs_per_episode <= 0:
        return 0
    return c.epochs_per_episode * math.ceil(n_episodes / c.batch_size)


# ---------------------------------------------------------------------- memory of sequences
class SequenceMemory(NamedTuple):
    data: SeqBatch  # leading dimension `capacity`
    size: jax.Array
    ptr: jax.Array


def sequence_memory_init(capacity: int, seq_len: int, obs_shape: tuple, act_dim: int,
                         obs_dtype=jnp.float32) -> SequenceMemory:
    f, z = jnp.float32, jnp.zeros((), jnp.int32)
    data = SeqBatch(
        obs=jnp.zeros((capacity, seq_len) + tuple(obs_shape), obs_dtype),
        action=jnp.zeros((capacity, seq_len, act_dim), f), r_task=jnp.zeros((capacity, seq_len), f),
        terminated=jnp.zeros((capacity, seq_len), f), f_demo=jnp.zeros((capacity, seq_len), f),
        f_s=jnp.zeros((capacity, seq_len), f), demo_len=jnp.zeros((capacity,), jnp.int32),
        ep_len=jnp.zeros((capacity,), jnp.int32),
    )
    return SequenceMemory(data, z, z)


@jax.jit
def sequence_memory_add(mem: SequenceMemory, seq: SeqBatch) -> SequenceMemory:
    """Store one packed sequence (fields without the batch dimension); a ring when full."""
    cap = mem.data.ep_len.shape[0]
    data = jax.tree.map(lambda a, x: a.at[mem.ptr].set(jnp.asarray(x, a.dtype)), mem.data, seq)
    return SequenceMemory(data, jnp.minimum(mem.size + 1, cap), (mem.ptr + 1) % cap)


def sample_indices(size, key, batch_size: int):
    """`batch_size` slots drawn uniformly from the `size` filled ones."""
    return jax.random.randint(key, (batch_size,), 0, jnp.maximum(size, 1))


def sequence_memory_sample(mem: SequenceMemory, key, batch_size: int) -> SeqBatch:
    idx = sample_indices(mem.size, key, batch_size)
    return jax.tree.map(lambda a: a[idx], mem.data)


def pack_sequence(demo: dict | None, episode: dict, seq_len: int) -> SeqBatch:
    """Pack a demonstration and an episode (NumPy dicts) into one fixed-length `SeqBatch` row.

    `demo`: `obs (Td, ...)`, `action (Td, A)`, optional `f_demo (Td,)` (default 1) and `f_s`.
    `episode`: `obs` of `T` or `T + 1` frames (the extra one: the observation after the last
    transition), `action (T, A)`, `r_task`, `terminated`, `f_demo`, optional `f_s` (default 0).
    """
    ep_len = len(episode["action"])
    demo_len = 0 if demo is None else len(demo["action"])
    if demo_len + ep_len + 1 > seq_len:
        raise ValueError(f"seq_len={seq_len} < demo {demo_len} + episode {ep_len} + 1 bootstrap frame")
    obs_ep = np.asarray(episode["obs"])
    obs = np.zeros((seq_len,) + obs_ep.shape[1:], obs_ep.dtype)
    act = np.zeros((seq_len, np.asarray(episode["action"]).shape[-1]), np.float32)
    r_task, term, f_demo, f_s = (np.zeros(seq_len, np.float32) for _ in range(4))
    if demo_len:
        obs[:demo_len] = demo["obs"]
        act[:demo_len] = demo["action"]
        f_demo[:demo_len] = demo.get("f_demo", 1.0)
        f_s[:demo_len] = demo.get("f_s", 0.0)
    e = slice(demo_len, demo_len + ep_len)
    obs[demo_len:demo_len + len(obs_ep)] = obs_ep
    act[e] = episode["action"]
    r_task[e] = episode["r_task"]
    term[e] = episode["terminated"]
    f_demo[e] = episode["f_demo"]
    f_s[e] = episode.get("f_s", 0.0)
    return SeqBatch(obs, act, r_task, term, f_demo, f_s, np.int32(demo_len), np.int32(ep_len))


def cut_sequences(batch: SeqBatch, length: int) -> SeqBatch:
    """The first `length` frames of every sequence (lengths unchanged)."""
    return batch._replace(**{k: getattr(batch, k)[:, :length] for k in
                             ("obs", "action", "r_task", "terminated", "f_demo", "f_s")})


def stack_sequences(seqs: list[SeqBatch]) -> SeqBatch:
    return SeqBatch(*(np.stack(x) for x in zip(*seqs)))


# ---------------------------------------------------------------------- the learner
@dataclass(frozen=True)
class SequenceLearner:
    """Static description of a sequence learner (hashable: the `self` of jitted methods)."""

    config: ReILConfig
    obs_shape: tuple[int, ...]
    act_dim: int = 2
    low: tuple[float, ...] = (-0.1, -0.4)
    high: tuple[float, ...] = (0.1, 0.4)
    latent: int = 100
    tc_length: int = 75
    tc_filters: int = 30
    prev_action: bool = False
    """Feed the executed `a_{t-1}` too (`reil.protocols.nav.NavSettings.prev_action` says which
    question it answers; the paper's model does not)."""
    critic_hidden: int = 100
    chunk_blocks: int = 8
    """TD3 blocks per jitted training call; the epoch schedule runs whole chunks."""
    length_buckets: int = 1
    """Each update computes over its minibatch cut after the longest sequence in it, rounded up
    to one of this many lengths (`length_cuts`); 1: always the memory's whole sequence length.
    Frames after a sequence's bootstrap frame change nothing an update sees (the model is causal,
    the losses are masked to the sequence), so a cut only saves work: the memory's slots hold a
    whole demonstration and a whole episode, 151 frames, where a target-hitting pair needs about
    50. With more than one length the critic's target noise is drawn per frame (`target_noise`),
    so that it does not depend on the cut either."""

    # --- the authors' navigation code where it reads the paper otherwise (diagnostics, issue 25;
    # github.com/ruke1ire/mobile-robot-hl at d1dc3a7, `src/mobile_robot_hl/mobile_robot_hl/`
    # written `mrh/` below). Off by default: the paper writes SPEC 2's loss and TD3's schedule.
    bc_form: str = "squared"
    """The behaviour-cloning error of the actor loss. "squared": `||pi(s) - a||^2`, as the paper
    writes it (SPEC 2). "euclidean": `||pi(s) - a||`, unsquared, in the actions' own units (m/s,
    rad/s), the authors' `compute_similarity` (`mrh/trainer/utils.py:51-55`, the actor loss of
    `TD3_SLRL`, `mrh/trainer/algorithms.py:232-234`). Near the supervisor's action its gradient
    keeps a unit length where the squared one vanishes. (The same lines weight agent frames by
    0.03, the paper's beta 0.1; `--set beta=0.03` gives theirs.)"""
    critic_action: str = "scaled"
    """How the critics take their query action (`MimeticSNAIL.critic_action`). "scaled": to
    [-1, 1] per dimension (ours); "raw": in m/s and rad/s, as the authors' critic concatenates
    `pre_output_latent` to its SNAIL features unchanged (`mrh/model/model.py:186-196`, fed the
    executed actions and the actor's by `mrh/trainer/algorithms.py:193, 244-248`). With the same
    weights, scaling divides an action by `(high - low) / 2 = (0.1, 0.4)`, so it multiplies
    `dQ/da` by 10 for `v` and 2.5 for `omega`: the Q term pulls on the actor that much harder."""
    schedule: str = "td3"
    """The between-episode updates (`train_epochs`). "td3": `epoch_updates` minibatches of
    `batch_size` sequences drawn uniformly, in TD3 blocks (`policy_delay` critic updates, then one
    actor update with `alpha Q`, then the targets). "authors": `TD3_SLRL.train_one_epoch`
    (`mrh/trainer/algorithms.py:133-276`; 10 epochs a session, `data/run_setup/oa_slrl_online_mim/
    train.yaml`): each epoch one pass over the stored sequences in random order, a sequence
    visited `v` times before skipped with probability `1 - exp(-replay_decay v)` (lines 145-155,
    `run_decay: -0.005`; the count grows on skipped visits too), each kept visit one minibatch
    (the authors': one sequence, `DataLoader(batch_size=None, shuffle=True)`, `mrh/trainer/
    trainer.py:52`; here `batch_size` of them) with one update of both critics, then one actor
    update (BC and f_tf every visit, `alpha Q` on every `policy_delay`-th visit, lines 224-257)
    and every target moved (lines 259-267). Over 100 episodes that is about 16,200 updates of
    each network: 4.8x TD3's 3,380 actor updates at the CPU preset (batch 8; 15.5x the paper
    preset's 1,040), though with one sequence a minibatch fewer sequences pass (16,200 against
    27,040)."""
    replay_decay: float = 0.005
    """The "authors" schedule's recency decay: a sequence's `v`-th revisit is kept with probability
    `exp(-replay_decay v)`."""

    def __post_init__(self):
        for name, allowed in (("bc_form", ("squared", "euclidean")), ("critic_action", ("scaled", "raw")),
                              ("schedule", ("td3", "authors"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if self.replay_decay < 0:
            raise ValueError(f"replay_decay must be >= 0, got {self.replay_decay}")
        if self.schedule == "authors" and self.length_buckets > 1:
            raise ValueError("the authors' schedule computes over whole sequences: length_buckets must be 1")
        c, default = self.config, ReILConfig()
        changed = [f for f in AUTHORS_CODE if getattr(c, f) != getattr(default, f)]
        if changed:  # diagnostics of the CartPole MLP learner only, not written for sequences
            raise ValueError(f"the sequence learner does not take {', '.join(changed)}")

    def _net(self, head: str) -> MimeticSNAIL:
        return MimeticSNAIL(
            head=head, act_dim=self.act_dim, low=tuple(self.low), high=tuple(self.high),
            encoder="cnn" if len(self.obs_shape) == 3 else "mlp", latent=self.latent,
            prev_action=self.prev_action, tc_length=self.tc_length, tc_filters=self.tc_filters,
            critic_hidden=self.critic_hidden, critic_action=self.critic_action,
        )

    @property
    def actor_net(self) -> MimeticSNAIL:
        return self._net("actor")

    @property
    def critic_net(self) -> MimeticSNAIL:
        return self._net("critic")

    # ---------------------------------------------------------------- initialisation
    def init(self, key) -> LearnerState:
        ka, kc1, kc2 = jax.random.split(key, 3)
        n = 2  # parameter shapes do not depend on the sequence length
        inp = Inputs(obs=jnp.zeros((1, n) + tuple(self.obs_shape), jnp.float32), f_demo_prev=jnp.zeros((1, n)),
                     t=jnp.ones((1, n)),
                     prev_action=jnp.zeros((1, n, self.act_dim)) if self.prev_action else None)
        actor = self.actor_net.init(ka, inp)
        cinp = inp._replace(action=jnp.zeros((1, n, self.act_dim)))
        critic = jax.tree.map(lambda a, b: jnp.stack([a, b]),
                              self.critic_net.init(kc1, cinp), self.critic_net.init(kc2, cinp))
        return LearnerState(
            actor=actor, critic=critic, actor_target=actor, critic_target=critic,
            actor_opt=actor_optimizer(self.config).init(actor),
            critic_opt=critic_optimizer(self.config).init(critic),
            step=jnp.zeros((), jnp.int32),
        )

    # ---------------------------------------------------------------- networks
    def pi(self, actor_params, inp: Inputs):
        """`(a, f_tf_logit)` per frame."""
        return self.actor_net.apply(actor_params, inp)

    def q(self, critic_params, inp: Inputs, action):
        """Both critics per frame: `(2, B, T)`."""
        inp = inp._replace(action=action)
        # A Python loop, not vmap: vmap over conv kernels becomes a grouped convolution, about
        # twice as slow on CPU (reil bench model).
        return jnp.stack([self.critic_net.apply(jax.tree.map(lambda p: p[i], critic_params), inp) for i in range(2)])

    @functools.partial(jax.jit, static_argnums=0)
    def value(self, state: LearnerState, inp: Inputs):
        """`min_i Q_i(s_t, pi(s_t))` per frame, `(B, T)`: the critics at the actor's own action,
        the smaller of the twins as the TD3 target takes it (the take-over predictor,
        `reil.algorithms.takeover`). Causal like `pi` and `q`: frame t reads frames up to t."""
        a, _ = self.pi(state.actor, inp)
        return jnp.min(self.q(state.critic, inp, a), axis=0)

    # ---------------------------------------------------------------- losses
    def critic_targets(self, state: LearnerState, batch: SeqBatch, key):
        """Per-frame TD targets `y (B, T)` (valid on `ep_mask`) and the frame targets they came from."""
        c = self.config
        inp = model_inputs(batch, self.prev_action)
        low, high = jnp.asarray(self.low), jnp.asarray(self.high)
        a_next, _ = self.pi(state.actor_target, inp)
        noise = jnp.clip(c.target_noise * self.target_noise(key, a_next.shape),
                         -c.target_noise_clip, c.target_noise_clip) * (high - low) / 2.0
        q_next = jnp.min(self.q(state.critic_target, inp, jnp.clip(a_next + noise, low, high)), axis=0)
        # Frame t bootstraps from frame t+1 of the same pass; the last column is never an episode frame.
        next_q = jnp.concatenate([q_next[:, 1:], jnp.zeros_like(q_next[:, :1])], axis=1)
        ft = frame_targets(batch, c)
        return jax.lax.stop_gradient(F.critic_target(ft.reward, ft.flags, c.gamma, next_q)), ft

    def target_noise(self, key, shape):
        """Standard normal noise `(B, T, A)` for TD3's target smoothing. With `length_buckets > 1`
        frame t's noise comes from `fold_in(key, t)`, the same whatever length the batch is cut to."""
        if self.length_buckets <= 1:
            return jax.random.normal(key, shape)
        b, t, a = shape
        per_frame = jax.vmap(lambda i: jax.random.normal(jax.random.fold_in(key, i), (b, a)))(jnp.arange(t))
        return jnp.swapaxes(per_frame, 0, 1)

    def critic_loss(self, critic_params, state: LearnerState, batch: SeqBatch, key):
        y, ft = self.critic_targets(state, batch, key)
        inp = model_inputs(batch, self.prev_action)
        q = self.q(critic_params, inp, batch.action)
        loss = sum(masked_mean((q[i] - y) ** 2, ft.ep_mask) for i in range(2))
        return loss, {"losses/critic": loss, "values/q": masked_mean(q[0], ft.ep_mask),
                      "values/target": masked_mean(y, ft.ep_mask)}

    def bc_error(self, a, a_sup):
        """Per frame: `||a - a_sup||^2` ("squared") or `||a - a_sup||` ("euclidean", `bc_form`)."""
        sq = jnp.sum((a - a_sup) ** 2, axis=-1)
        if self.bc_form == "squared":
            return sq
        # the norm's gradient at 0 is 0/0: NaN even on masked frames, so take the root where sq > 0 only
        pos = sq > 0.0
        return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)

    def actor_terms(self, actor_params, critic_params, batch: SeqBatch, use_q: bool):
        """`(q, bc, tf, mask, aux)`: the actor loss's three parts per frame (`alpha Q(s, pi(s))`,
        the weighted BC error, the f_tf BCE) and the frames it averages over. `aux`: the norms of
        the Q and BC parts' gradients with respect to the actor's actions (`grads/q_action`,
        `grads/bc_action`, over the minibatch's frames), a cheap pair - one more pass back
        through the critics' heads, where the action enters - that says which part pulls the
        actor harder."""
        c = self.config
        inp = model_inputs(batch, self.prev_action)
        a, tf_logit = self.pi(actor_params, inp)
        _, mask = segment_masks(batch.demo_len, batch.ep_len, batch.f_demo.shape[1])
        if c.sample_from == "supervisor":
            mask = mask * batch.f_demo  # HG-DAgger learns from supervisor frames only
        mean_cotangent = mask / jnp.maximum(jnp.sum(mask), 1.0)  # d masked_mean(x, mask) / dx
        w = F.bc_weight(batch.f_demo, c.beta) if c.bc else jnp.zeros_like(batch.f_demo)
        bc, bc_vjp = jax.vjp(lambda a_: w * self.bc_error(a_, batch.action), a)
        aux = {"grads/bc_action": jnp.linalg.norm(bc_vjp(mean_cotangent)[0])}
        if use_q:
            q, q_vjp = jax.vjp(lambda a_: c.alpha * self.q(critic_params, inp, a_)[0], a)
            aux["grads/q_action"] = jnp.linalg.norm(q_vjp(mean_cotangent)[0])
        else:
            q, aux["grads/q_action"] = jnp.zeros_like(batch.f_demo), jnp.zeros(())
        tf = optax.sigmoid_binary_cross_entropy(tf_logit, batch.f_s)
        return q, bc, tf, mask, jax.lax.stop_gradient(aux)

    def actor_loss(self, actor_params, critic_params, batch: SeqBatch, use_q: bool):
        """`-J(theta)` plus the f_tf BCE, averaged over the episode's frames."""
        q, bc, tf, mask, aux = self.actor_terms(actor_params, critic_params, batch, use_q)
        loss = masked_mean(-q + bc + tf, mask)  # the f_tf BCE unweighted, as the paper adds it
        return loss, {"losses/actor": loss, "losses/bc": masked_mean(bc, mask), "losses/tf": masked_mean(tf, mask),
                      **aux}

    @functools.partial(jax.jit, static_argnums=0)
    def actor_gradient_norms(self, state: LearnerState, batch: SeqBatch) -> dict:
        """The global norms of the Q part's and the BC part's gradients with respect to the actor's
        parameters on `batch` (`grads/q_params`, `grads/bc_params`): two more backward passes,
        for occasional logging (experiments/nav_degradation.py), not every update."""
        def part(i):
            def f(p):
                terms = self.actor_terms(p, state.critic, batch, bool(self.config.critic))
                return masked_mean(terms[i], terms[3])
            return f
        gq = jax.grad(part(0))(state.actor) if self.config.critic else None
        gbc = jax.grad(part(1))(state.actor)
        def norm(tree):
            return jnp.sqrt(sum(jnp.sum(x ** 2) for x in jax.tree.leaves(tree)))
        return {"grads/q_params": norm(gq) if gq is not None else jnp.zeros(()), "grads/bc_params": norm(gbc)}

    # ---------------------------------------------------------------- updates
    def update_critic(self, state: LearnerState, batch: SeqBatch, key):
        return critic_step(self.config, self.critic_loss, state, batch, key)

    def update_actor(self, state: LearnerState, batch: SeqBatch, use_q: bool = True):
        return actor_step(self.config, self.actor_loss, state, batch, use_q)

    def block_keys(self, key):
        """The keys of one TD3 block: `(sample, noise)` per critic update, then the actor's sample."""
        critic = []
        if self.config.critic:
            for _ in range(self.config.policy_delay):
                key, kb, kn = jax.random.split(key, 3)
                critic.append((kb, kn))
        key, kb = jax.random.split(key)
        return critic, kb

    def train_block(self, state: LearnerState, memory: SequenceMemory, key):
        """`policy_delay` critic updates then one delayed actor update (one actor update without a critic)."""
        critic_keys, actor_key = self.block_keys(key)
        b = self.config.batch_size
        return self._block(state, [(sequence_memory_sample(memory, kb, b), kn) for kb, kn in critic_keys],
                           sequence_memory_sample(memory, actor_key, b))

    def _block(self, state: LearnerState, critic: list, actor_batch: SeqBatch):
        """One TD3 block on given minibatches: `critic` is `[(batch, noise key)]`."""
        metrics = {}
        for batch, kn in critic:
            state, metrics = self.update_critic(state, batch, kn)
        state, am = self.update_actor(state, actor_batch)
        return state, {**metrics, **am}

    @property
    def updates_per_block(self) -> int:
        return self.config.policy_delay if self.config.critic else 1

    def train_chunk(self, state: LearnerState, memory: SequenceMemory, key):
        """`chunk_blocks` TD3 blocks in one compiled call; metrics of the last block. With
        `length_buckets > 1` the chunk's minibatches are drawn first, on the host (`plan_chunk`),
        and the compiled call computes over their frames only."""
        if len(self.length_cuts(memory.data.f_demo.shape[1])) == 1:
            return self._train_chunk_whole(state, memory, key)
        return self._train_chunk_cut(state, memory, *self.plan_chunk(memory, key))

    def plan_chunk(self, memory: SequenceMemory, key):
        """`(plan, length)`: per block of the chunk `([(indices, noise key)] per critic update, the
        actor's indices)`, drawn with `train_block`'s keys, and the shortest `length_cuts` length
        that holds every drawn sequence with its bootstrap frame."""
        b = self.config.batch_size
        plan = []
        for k in jax.random.split(key, self.chunk_blocks):
            critic_keys, actor_key = self.block_keys(k)
            plan.append(([(sample_indices(memory.size, kb, b), kn) for kb, kn in critic_keys],
                         sample_indices(memory.size, actor_key, b)))
        drawn = np.concatenate([np.asarray(i) for crit, a in plan for i in [*(x for x, _ in crit), a]])
        longest = int(np.asarray(memory.data.demo_len + memory.data.ep_len)[drawn].max()) + 1
        return plan, next(n for n in self.length_cuts(memory.data.f_demo.shape[1]) if n >= longest)

    def length_cuts(self, seq_len: int) -> tuple[int, ...]:
        """The lengths a minibatch of `seq_len`-frame slots may be cut to (`length_buckets` of them,
        evenly spaced: one compiled chunk per length used)."""
        n = max(1, min(self.length_buckets, seq_len))
        return tuple(sorted({math.ceil(seq_len * (i + 1) / n) for i in range(n)}))

    @functools.partial(jax.jit, static_argnums=0)
    def _train_chunk_whole(self, state: LearnerState, memory: SequenceMemory, key):
        # A Python loop, not `lax.scan`: XLA's CPU backend ran this model's updates about 20x
        # slower inside a while loop (a ReIL block at the CPU sizes: 16 s in a scan, 0.8 s
        # unrolled), so the blocks are unrolled; compile time grows with `chunk_blocks`. The same
        # held for `lax.switch` in a first version (several times slower), hence the host-side cut.
        metrics = None
        for k in jax.random.split(key, self.chunk_blocks):
            state, metrics = self.train_block(state, memory, k)
        return state, metrics

    @functools.partial(jax.jit, static_argnums=(0, 4))
    def _train_chunk_cut(self, state: LearnerState, memory: SequenceMemory, plan, length: int):
        """`train_block`'s updates on the minibatches `plan` names, each cut to `length` frames."""
        def batch(idx):
            return cut_sequences(jax.tree.map(lambda a: a[idx], memory.data), length)
        metrics = None
        for critic, actor_idx in plan:
            state, metrics = self._block(state, [(batch(i), kn) for i, kn in critic], batch(actor_idx))
        return state, metrics

    @property
    def updates_per_chunk(self) -> int:
        return self.chunk_blocks * self.updates_per_block

    def n_chunks(self, n_updates: int) -> int:
        """Chunks that cover `n_updates` learner updates (rounded up to whole chunks)."""
        return math.ceil(max(n_updates, 0) / self.updates_per_chunk)

    def train_epochs(self, state: LearnerState, memory: SequenceMemory, key, n_episodes: int):
        """The between-episode schedule of SPEC 4: `epoch_updates(n_episodes)` updates, in chunks
        (with `schedule="authors"`: `authors_plan`'s updates, one compiled call each)."""
        if self.schedule == "authors":
            return self._train_authors(state, memory, self.authors_plan(memory, key))
        metrics = None
        n = self.n_chunks(epoch_updates(n_episodes, self.config))
        for k in jax.random.split(key, n) if n else ():
            state, metrics = self.train_chunk(state, memory, k)
        return state, metrics

    # ---------------------------------------------------------------- the authors' schedule
    def authors_plan(self, memory: SequenceMemory, key) -> list[tuple[np.ndarray, jax.Array, bool]]:
        """The updates of `schedule="authors"` after an episode: `[(slots (batch_size,), critic
        noise key, use_q)]`. Each of the `epochs_per_episode` epochs visits every stored sequence
        once in a random order and keeps a visit with probability `exp(-replay_decay v)`, `v` the
        sequence's earlier visits. Every epoch after every episode visits every sequence once, so
        `v = epochs_per_episode * age + epoch`, `age` the episodes stored after it: the visit
        counts need no state of their own, and a resumed run draws what it would have drawn.
        Kept visits fill minibatches of `batch_size` in order (an epoch's last one, if short,
        repeats its own sequences); a minibatch takes `alpha Q` if the visit that completed it is
        a `policy_delay`-th one, counting skipped visits, as the authors' `j` does."""
        size, ptr = int(memory.size), int(memory.ptr)
        cap = int(memory.data.ep_len.shape[0])
        c = self.config
        if size == 0 or c.epochs_per_episode <= 0:
            return []
        age = (ptr - 1 - np.arange(size)) % cap  # 0: the newest sequence
        plan = []
        for e, k in enumerate(jax.random.split(key, c.epochs_per_episode)):
            kp, ku, kn = jax.random.split(k, 3)
            order = np.asarray(jax.random.permutation(kp, size))
            keep = np.asarray(jax.random.uniform(ku, (size,))) < np.exp(-self.replay_decay * (
                c.epochs_per_episode * age[order] + e))
            pending: list[int] = []
            for j, (slot, kept) in enumerate(zip(order, keep)):
                pending += [int(slot)] if kept else []
                if len(pending) == c.batch_size or (pending and j == size - 1):
                    plan.append((np.resize(np.asarray(pending, np.int32), c.batch_size), jax.random.fold_in(kn, j),
                                 j % c.policy_delay == c.policy_delay - 1))
                    pending = []
        return plan

    def _train_authors(self, state: LearnerState, memory: SequenceMemory, plan):
        """`authors_plan`'s updates; the metrics of the last one (its Q-gradient norm from the last
        update that had the Q term)."""
        metrics, q_grad = None, None
        for idx, kn, use_q in plan:
            state, metrics = self._authors_update(state, memory, jnp.asarray(idx), kn, bool(use_q and self.config.critic))
            if use_q:
                q_grad = metrics["grads/q_action"]
        if metrics is not None and q_grad is not None:
            metrics = {**metrics, "grads/q_action": q_grad}
        return state, metrics

    @functools.partial(jax.jit, static_argnums=(0, 5))
    def _authors_update(self, state: LearnerState, memory: SequenceMemory, idx, key, use_q: bool):
        """One visit of the authors' epoch: both critics, then the actor (BC, f_tf, `alpha Q` if
        `use_q`) and every target (`actor_step`'s Polyak)."""
        batch = jax.tree.map(lambda a: a[idx], memory.data)
        metrics = {}
        if self.config.critic:
            state, metrics = self.update_critic(state, batch, key)
        state, am = self.update_actor(state, batch, use_q)
        return state, {**metrics, **am}

    def warm_up(self, state: LearnerState, memory: SequenceMemory, key) -> LearnerState:
        """Compile what `train_epochs` runs; returns the trained state, for the caller to discard."""
        if self.schedule == "authors":
            idx = jnp.zeros((self.config.batch_size,), jnp.int32)
            for use_q in sorted({False, bool(self.config.critic)}):
                state, _ = self._authors_update(state, memory, idx, key, use_q)
            return state
        return self.train_chunk(state, memory, key)[0]

    def policy(self, state: LearnerState, capacity: int = 256) -> "SequencePolicy":
        return SequencePolicy(self.actor_net, state.actor, capacity)


# ---------------------------------------------------------------------- acting
@functools.lru_cache(maxsize=None)
def _jitted_step(model: MimeticSNAIL):
    return jax.jit(lambda p, i, c: model.apply(p, i, c, method=MimeticSNAIL.step))


class SequencePolicy:
    """The acting policy for the control loop: `reset(demo)` then `act(obs, f_demo_prev)` per step.

    One jitted cached step per control tick; `reset` feeds the demonstration through the same step
    (time index 1..T_demo) so the cache equals the full pass over `[demo, episode]`.
    """

    def __init__(self, model: MimeticSNAIL, params, capacity: int = 256):
        self.model, self.params, self.capacity = model, params, capacity
        self._step = _jitted_step(model)
        self.reset(None)

    def _feed(self, obs, f_demo_prev, prev_action, t):
        if self.n_frames >= self.capacity:
            raise RuntimeError(f"context capacity {self.capacity} frames exceeded; make the policy with a larger one")
        inp = Inputs(obs=jnp.asarray(obs)[None], f_demo_prev=jnp.asarray([f_demo_prev], jnp.float32),
                     t=jnp.asarray([t], jnp.float32),
                     prev_action=jnp.asarray(prev_action, jnp.float32)[None] if self.model.prev_action else None)
        out, self.cache = self._step(self.params, inp, self.cache)
        self.n_frames += 1
        return out

    def reset(self, demo: dict | None = None) -> None:
        """Start an episode conditioned on `demo` (`obs`, `action`, optional `f_demo`), or on none."""
        self.cache = init_cache(self.model, 1, self.capacity)
        self.n_frames, self.t = 0, 0
        zero = np.zeros(self.model.act_dim, np.float32)
        self.last_action = zero
        if demo is None:
            return
        f_demo = np.broadcast_to(np.asarray(demo.get("f_demo", 1.0), np.float32), (len(demo["action"]),))
        for i in range(len(demo["action"])):
            f_prev = DEMO_START_F_DEMO_PREV if i == 0 else f_demo[i - 1]
            a_prev = zero if i == 0 else demo["action"][i - 1]
            self._feed(demo["obs"][i], f_prev, a_prev, i + 1)

    def act(self, obs, f_demo_prev: float, prev_action=None):
        """The agent's action for this frame and `P(f_tf)`; `prev_action` is the executed `a_{t-1}`
        (defaults to this policy's previous output; only read by models with `prev_action`)."""
        self.t += 1
        if self.t == 1:
            f_demo_prev, prev_action = EPISODE_START_F_DEMO_PREV, np.zeros(self.model.act_dim, np.float32)
        a_prev = self.last_action if prev_action is None else prev_action
        a, tf_logit = self._feed(obs, f_demo_prev, a_prev, self.t)
        a = np.asarray(a[0])
        self.last_action = a
        return a, float(jax.nn.sigmoid(tf_logit[0]))


__all__ = ["SeqBatch", "SequenceMemory", "SequenceLearner", "SequencePolicy", "FrameTargets", "segment_masks",
           "time_index", "previous_in_segment", "model_inputs", "frame_targets", "epoch_updates",
           "sequence_memory_init", "sequence_memory_add", "sequence_memory_sample", "pack_sequence",
           "stack_sequences", "cut_sequences", "sample_indices", "masked_mean"]
