"""The ReIL learner: TD3 with intervention-aware targets plus weighted behaviour cloning.

Pure functions over an explicit `LearnerState` (purejaxrl style): `init`, `update_critic`,
`update_actor`, and `train`, which `lax.scan`s U/S updates over minibatches drawn from the
replay memory inside one compiled call. Every SPEC 2 variant is this learner with other
switches in its `ReILConfig`; the flags, rewards and targets come from `reil.algorithms.flags`.

Paper objective (maximised), Eq. 7:
    J(theta) = sum alpha Q_phi(s, pi(s)) - (f_demo + beta (1 - f_demo)) ||pi(s) - a||^2
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from reil.algorithms import flags as F
from reil.algorithms.config import ReILConfig
from reil.data.buffer import Batch, ReplayBuffer, buffer_sample, check_memory_size
from reil.models.mlp import Actor, Critic


class LearnerState(NamedTuple):
    actor: dict
    critic: dict  # two critics stacked on a leading axis of size 2
    actor_target: dict
    critic_target: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array  # critic updates so far (actor updates when there is no critic)


def actor_optimizer(c: ReILConfig) -> optax.GradientTransformation:
    # PyTorch Adam(weight_decay=...) adds the L2 gradient before the moments (coupled decay),
    # which is what the paper's "Decay" column was run with; AdamW would be a different method.
    # `optax.flatten`: one vector instead of a leaf per layer - the same maths in far fewer
    # kernels, which is what the tiny networks' update time is made of on a CPU.
    return optax.flatten(optax.chain(optax.add_decayed_weights(c.actor_weight_decay), optax.adam(c.actor_lr)))


def critic_optimizer(c: ReILConfig) -> optax.GradientTransformation:
    return optax.flatten(optax.adam(c.critic_lr))


def critic_step(c: ReILConfig, critic_loss, state: LearnerState, batch, aux):
    """One optimiser step of the twin critics on `critic_loss(critic_params, state, batch, aux)`.

    Shared by the MLP learner and the sequence learner: only their losses differ.
    """
    grads, m = jax.grad(critic_loss, has_aux=True)(state.critic, state, batch, aux)
    updates, opt = critic_optimizer(c).update(grads, state.critic_opt, state.critic)
    return state._replace(critic=optax.apply_updates(state.critic, updates), critic_opt=opt, step=state.step + 1), m


def polyak_targets(c: ReILConfig, state: LearnerState) -> LearnerState:
    """Move every target network by Polyak rate `tau` towards its network."""
    polyak = lambda t, p: (1.0 - c.tau) * t + c.tau * p  # noqa: E731
    return state._replace(
        actor_target=jax.tree.map(polyak, state.actor_target, state.actor),
        critic_target=jax.tree.map(polyak, state.critic_target, state.critic) if c.critic else state.critic_target,
    )


def actor_step(c: ReILConfig, actor_loss, state: LearnerState, batch, use_q: bool = True):
    """One actor step on `actor_loss(actor_params, critic_params, batch, use_q)`, then Polyak
    averaging of every target network (TD3 moves the targets with the delayed actor)."""
    if not (c.bc or (use_q and c.critic)):
        # nothing to descend (Only RL between its `alpha Q` steps, `actor_every_update`): an Adam
        # step on a zero loss would still move the actor by its moments and the weight decay
        return polyak_targets(c, state), _no_actor_metrics()
    grads, m = jax.grad(actor_loss, has_aux=True)(state.actor, state.critic, batch, use_q and c.critic)
    updates, opt = actor_optimizer(c).update(grads, state.actor_opt, state.actor)
    state = polyak_targets(c, state._replace(actor=optax.apply_updates(state.actor, updates), actor_opt=opt))
    if not c.critic:
        state = state._replace(step=state.step + 1)
    return state, m


def _no_actor_metrics() -> dict:
    # zeros, not NaN: a NaN here would look like a diverged loss to the NaN guard
    return {"losses/actor": jnp.zeros(()), "losses/bc": jnp.zeros(()), "actor_updated": jnp.zeros(())}


@dataclass(frozen=True)
class Learner:
    """Static description of a learner (hashable: it is the `self` of jitted methods)."""

    config: ReILConfig
    obs_dim: int
    act_dim: int
    low: tuple[float, ...] = (-1.0,)
    high: tuple[float, ...] = (1.0,)

    def __post_init__(self):
        check_memory_size(self.config.buffer_capacity, self.obs_dim, self.act_dim)  # before any allocation

    @property
    def actor_net(self) -> Actor:
        c = self.config
        return Actor(self.act_dim, c.hidden, c.activation, c.squash, self.low, self.high)

    @property
    def critic_net(self) -> Critic:
        return Critic(self.config.hidden, self.config.activation)

    # ---------------------------------------------------------------- initialisation
    def init(self, key: jax.Array) -> LearnerState:
        ka, kc1, kc2 = jax.random.split(key, 3)
        obs = jnp.zeros((1, self.obs_dim), jnp.float32)
        act = jnp.zeros((1, self.act_dim), jnp.float32)
        actor = self.actor_net.init(ka, obs)
        if self.config.twin_critic_init == "copy":
            kc2 = kc1  # the authors' code: the second critic is a copy of the first
        critic = jax.tree.map(lambda a, b: jnp.stack([a, b]),
                              self.critic_net.init(kc1, obs, act), self.critic_net.init(kc2, obs, act))
        return LearnerState(
            actor=actor, critic=critic, actor_target=actor, critic_target=critic,
            actor_opt=actor_optimizer(self.config).init(actor),
            critic_opt=critic_optimizer(self.config).init(critic),
            step=jnp.zeros((), jnp.int32),
        )

    # ---------------------------------------------------------------- networks
    def pi(self, actor_params, obs):
        return self.actor_net.apply(actor_params, obs)

    def q(self, critic_params, obs, action):
        """Both critics: shape (2, batch)."""
        return jax.vmap(self.critic_net.apply, in_axes=(0, None, None))(critic_params, obs, action)

    def q1(self, critic_params, obs, action):
        """The first critic alone (the actor objective uses `Q_1`, as TD3 does)."""
        return self.critic_net.apply(jax.tree.map(lambda x: x[0], critic_params), obs, action)

    def value(self, state: LearnerState, obs):
        """`min_i Q_i(s, pi(s))` of the online networks: the take-over predictor's input
        (`reil.algorithms.takeover`)."""
        return jnp.min(self.q(state.critic, obs, self.pi(state.actor, obs)), axis=0)

    @functools.partial(jax.jit, static_argnums=0)
    def act(self, actor_params, obs):
        """The deterministic policy, jitted, for the interaction loop."""
        return self.pi(actor_params, obs)

    # ---------------------------------------------------------------- losses
    def critic_targets(self, state: LearnerState, batch: Batch, noise):
        """`y_t` of SPEC 2 for every row, with TD3's clipped target-policy smoothing.

        `noise` is standard normal with the shape of `batch.action`.
        """
        c = self.config
        low, high = jnp.asarray(self.low), jnp.asarray(self.high)
        if c.target_noise_form == "mixture":
            # the authors' code: one uniform draw for the whole minibatch, mixed in with weight
            # `target_noise`; U(low, high) from the row-0 normal draw by its CDF
            u = jax.scipy.special.ndtr(noise[:1])
            next_action = (1.0 - c.target_noise) * self.pi(state.actor_target, batch.next_obs) \
                + c.target_noise * (low + u * (high - low))
        else:
            noise = jnp.clip(c.target_noise * noise, -c.target_noise_clip, c.target_noise_clip) * (high - low) / 2.0
            next_action = jnp.clip(self.pi(state.actor_target, batch.next_obs) + noise, low, high)
        next_q = jnp.min(self.q(state.critic_target, batch.next_obs, next_action), axis=0)
        flags = F.compute_flags(batch.f_demo, batch.f_demo_next, batch.terminated, use_omega_int=c.use_omega_int)
        rew = F.reward(batch.r_task, batch.f_demo, flags, kind=c.reward, r_int=c.r_int)
        target = F.broadcast_critic_target if c.critic_target_form == "broadcast" else F.critic_target
        return jax.lax.stop_gradient(target(rew, flags, c.gamma, next_q))

    def critic_loss(self, critic_params, state: LearnerState, batch: Batch, noise):
        """Both critics regress on the same target: `sum_i mean (Q_i(s, a) - y)^2`."""
        y = self.critic_targets(state, batch, noise)
        q = self.q(critic_params, batch.obs, batch.action)
        loss = jnp.sum(jnp.mean((q - y[None]) ** 2, axis=1))
        return loss, {"losses/critic": loss, "values/q": jnp.mean(q), "values/target": jnp.mean(y)}

    def actor_loss(self, actor_params, critic_params, batch: Batch, use_q: bool):
        """`-J(theta)` per minibatch row, averaged: `-alpha Q1(s, pi(s)) + w ||pi(s) - a||^2`."""
        c = self.config
        pi = self.pi(actor_params, batch.obs)
        q_term = c.alpha * self.q1(critic_params, batch.obs, pi) if use_q else jnp.zeros(pi.shape[0])
        w = F.bc_weight(batch.f_demo, c.beta) if c.bc else jnp.zeros(pi.shape[0])
        if self.masks_supervisor_rows:
            # the authors' HG-DAgger: the mean over the supervisor rows of a whole-memory minibatch
            w = batch.f_demo * w.shape[0] / jnp.maximum(jnp.sum(batch.f_demo), 1.0)
        bc_err = jnp.sum((pi - batch.action) ** 2, axis=-1)
        loss = jnp.mean(-q_term + w * bc_err)
        return loss, {"losses/actor": loss, "losses/bc": jnp.mean(w * bc_err), "actor_updated": jnp.ones(())}

    # ---------------------------------------------------------------- updates
    def update_critic(self, state: LearnerState, batch: Batch, noise):
        return critic_step(self.config, self.critic_loss, state, batch, noise)

    def update_actor(self, state: LearnerState, batch: Batch, use_q: bool = True):
        new, m = actor_step(self.config, self.actor_loss, state, batch, use_q)
        if self.masks_supervisor_rows:
            # no supervisor row in the minibatch: no step (the authors' `return`, trainer.py:208-209).
            # A select, not a `lax.cond`: under `vmap` over seeds the update counter stays one
            # shared number (it counts the updates tried, as `own_steps` does)
            moved = jnp.any(batch.f_demo > 0)
            keep = lambda n, o: jnp.where(moved, n, o)  # noqa: E731
            new = jax.tree.map(keep, new._replace(step=state.step), state)._replace(step=new.step)
            m = {k: jnp.where(moved, v, 0.0) for k, v in m.items()}
        return new, m

    @property
    def masks_supervisor_rows(self) -> bool:
        """HG-DAgger's minibatch as the authors draw it (`supervisor_rows='masked'`)."""
        return self.config.sample_from == "supervisor" and self.config.supervisor_rows == "masked"

    def sample(self, buffer: ReplayBuffer, key, n_updates: int):
        """The minibatches and target-policy noise of `n_updates` updates, drawn at once (one
        gather and one RNG call per compiled call instead of one per update)."""
        c = self.config
        kb, kn = jax.random.split(key)
        supervisor_only = c.sample_from == "supervisor" and not self.masks_supervisor_rows
        batches = buffer_sample(buffer, kb, (n_updates, c.batch_size), supervisor_only)
        return batches, jax.random.normal(kn, (n_updates, c.batch_size, self.act_dim))

    def update_on(self, state: LearnerState, batch: Batch, noise):
        """One learner update on a given minibatch: a critic step, and the actor + targets after
        every `policy_delay`-th critic step (TD3 uses one minibatch for both, as does the
        reference). Without a critic (BC-only variants) every update is an actor step."""
        c = self.config
        if not c.critic:
            return self.update_actor(state, batch)
        state, cm = self.update_critic(state, batch, noise)
        between = (lambda st: self.update_actor(st, batch, use_q=False)) if c.actor_every_update \
            else (lambda st: (st, _no_actor_metrics()))
        state, am = jax.lax.cond(state.step % c.policy_delay == 0, lambda st: self.update_actor(st, batch), between,
                                 state)
        return state, {**cm, **am}

    def update(self, state: LearnerState, buffer: ReplayBuffer, key):
        """One learner update with its own minibatch from `buffer`."""
        batches, noise = self.sample(buffer, key, 1)
        return self.update_on(state, jax.tree.map(lambda x: x[0], batches), noise[0])

    @functools.partial(jax.jit, static_argnums=(0, 4))
    def train(self, state: LearnerState, buffer: ReplayBuffer, key, n_updates: int):
        """`n_updates` learner updates in one compiled call (`lax.scan`).

        When `n_updates` is a multiple of `policy_delay` (U/S = 50, U/P = 2) the scan runs over
        blocks of `policy_delay` critic steps followed by one actor step - the same schedule as
        `update_on`'s counter whenever calls start aligned, which they do when every call is such
        a multiple, without a branch per update. Returns the new state and the metrics of the
        last update (actor metrics of the last update that moved the actor).
        """
        if n_updates <= 0:
            return state, self.zero_metrics()
        c = self.config
        batches, noise = self.sample(buffer, key, n_updates)
        d = c.policy_delay
        if c.critic and n_updates % d == 0:
            blocks = jax.tree.map(lambda x: x.reshape((n_updates // d, d) + x.shape[1:]), (batches, noise))

            def block(st, xs):
                bs, ns = xs
                for i in range(d):
                    b = jax.tree.map(lambda x: x[i], bs)
                    st, cm = self.update_critic(st, b, ns[i])
                    if c.actor_every_update and i < d - 1:  # BC alone between the `alpha Q` steps
                        st, _ = self.update_actor(st, b, use_q=False)
                st, am = self.update_actor(st, jax.tree.map(lambda x: x[d - 1], bs))
                return st, {**cm, **am}

            state, metrics = jax.lax.scan(block, state, blocks)
        else:
            state, metrics = jax.lax.scan(lambda st, xs: self.update_on(st, *xs), state, (batches, noise))
        return state, _last_update(metrics)

    @functools.partial(jax.jit, static_argnums=(0, 4))
    def pretrain_bc(self, state: LearnerState, buffer: ReplayBuffer, key, n_updates: int):
        """BC pre-training on whole-task supervisor demonstrations (the `-pretrained` variants)."""
        c = self.config

        def body(st, k):
            batch = buffer_sample(buffer, k, c.batch_size, supervisor_only=True)
            return self.update_actor(st, batch, use_q=False)

        state, metrics = jax.lax.scan(body, state, jax.random.split(key, n_updates))
        return state, _last_update(metrics)

    def zero_metrics(self) -> dict:
        names = ["losses/actor", "losses/bc"] + (["losses/critic", "values/q", "values/target"] if self.config.critic else [])
        return {n: jnp.zeros(()) for n in names}


def _last_update(metrics: dict) -> dict:
    """The metrics of the last update of a scan; actor metrics from the last update that moved
    the actor (critic-only updates carry placeholders)."""
    moved = metrics.pop("actor_updated") > 0.5
    idx = jnp.where(jnp.any(moved), jnp.max(jnp.where(moved, jnp.arange(moved.shape[0]), -1)), moved.shape[0] - 1)
    return {k: (v[idx] if k in ("losses/actor", "losses/bc") else v[-1]) for k, v in metrics.items()}
