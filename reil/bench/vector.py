"""The CartPole online protocol (SPEC 3) as one pure JAX step, run for many seeds side by side.

`seed_step` is one environment step of one seed - what `reil.interaction.loop.run_episode`,
`OnlineLearner.observe` and the episode bookkeeping of `reil.interaction.train.train` do in
Python - written over an explicit `RunState`:

    f_demo_t decided once (on the reset obs, later as f_demo_next of the previous step)
    a_t = expert(s_t) if f_demo_t else clip(pi(s_t));  executed = clip(gain * a_t + offset(noise_g))
    s_{t+1} = cartpole_step(s_t, executed);  terminated = cartpole_failed(s_{t+1})
    last = terminated or t + 1 >= 3000 (TimeLimit) or g + 1 >= budget
    f_demo_next = f_demo_t if last else supervisor_drives(s_{t+1}, f_demo_t)
    row -> replay memory; then, once it holds a minibatch, learner.train(..., train_key(seed, g), U/S)

The physics, the `D_good` rule, the replay memory and the learner update are the project's own
(`reil.envs.cartpole`, `reil.supervisors.cartpole`, `reil.data.buffer`, `Learner.train`): only
the control flow of the Python loop is restated here, and `tests/test_bench_cartpole.py` checks it
against the loop step for step. `run_chunk` `jax.vmap`s the step over seeds and `lax.scan`s it
over environment steps; a run that is over (success or budget) is masked: its state stays frozen
while the others go on.

Randomness is the single run's (`reil.interaction.seeding`): reset states of episode `e` from
`episode_seed(seed, e)` (drawn on the host, `reset_table`), noise row `g` of `noise_table`,
learner keys `fold_in(PRNGKey(seed), g)` and the initial state from `PRNGKey(seed)`.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from reil.algorithms.reil import Learner, LearnerState
from reil.data.buffer import Batch, ReplayBuffer, buffer_add, buffer_init
from reil.envs.cartpole import MAX_EPISODE_STEPS, R_TASK, RESET_BOUND, cartpole_failed, cartpole_step
from reil.interaction.loop import exploration_gain, exploration_offset
from reil.interaction.seeding import episode_seed, learner_key, noise_table
from reil.models.mlp import Actor
from reil.supervisors.cartpole import SPEC_D_GOOD, DGood, supervisor_drives
from reil.tasks import get_task

SUCCESS_LEN = get_task("cartpole").success_len  # SPEC 3, from the task registry (its one home)


class EnvCarry(NamedTuple):
    """The interaction state of one seed (all scalars but `obs`)."""

    obs: jax.Array  # (obs_dim,) float32
    f_demo: jax.Array  # int32: who drives the current step, decided on the previous step
    t: jax.Array  # step index within the episode
    episode: jax.Array  # current episode index; after the run, the number of episodes
    env_steps: jax.Array  # global environment step g of the current step
    supervised_steps: jax.Array
    agent_run: jax.Array  # current run of agent-controlled steps in this episode
    ep_max_run: jax.Array  # longest such run so far in this episode
    success: jax.Array  # bool
    done: jax.Array  # bool: success or budget reached; the run's state is frozen from here on
    reset_overflow: jax.Array  # bool: an episode needed a reset state beyond the host's table
    finite: jax.Array  # bool: every loss so far was finite


class RunState(NamedTuple):
    learner: LearnerState
    buffer: ReplayBuffer
    env: EnvCarry


class StepLog(NamedTuple):
    """Per-step record (the host rebuilds episodes from it)."""

    active: jax.Array  # the step happened (the run was not over before it)
    f_demo: jax.Array  # int8
    last: jax.Array  # the step ended an episode


@dataclass(frozen=True)
class ExpertSpec:
    """The supervisor's actor network (hashable; its parameters travel as an argument)."""

    act_dim: int
    hidden: tuple[int, ...]
    activation: str
    squash: str
    low: tuple[float, ...]
    high: tuple[float, ...]

    @classmethod
    def from_meta(cls, meta: dict) -> "ExpertSpec":
        return cls(int(meta["act_dim"]), tuple(meta["hidden"]), meta["activation"], meta["squash"],
                   tuple(meta["low"]), tuple(meta["high"]))

    def apply(self, params, obs):
        return Actor(self.act_dim, self.hidden, self.activation, self.squash, self.low, self.high).apply(params, obs)


@dataclass(frozen=True)
class Protocol:
    """Static description of a vectorised benchmark (the `self` of the jitted chunk)."""

    learner: Learner
    expert: ExpertSpec
    budget: int
    max_episode_steps: int = MAX_EPISODE_STEPS
    success_len: int = SUCCESS_LEN
    d_good: DGood = SPEC_D_GOOD  # the supervisor's rule (SPEC 3 unless a diagnostic asks otherwise)
    shared_step: bool = True
    """Keep `LearnerState.step` unbatched: every live run has made the same number of updates, so
    the TD3 delay's `lax.cond` stays a branch instead of becoming a select over both updates."""
    seed_group: int = 0
    """Seeds vmapped together; a chunk runs its groups one after the other (`lax.map`), 0: all
    in one group. Cache blocking: the update of 20 seeds at once streams every seed's
    parameters, moments and targets (about 0.6 MB each) through every kernel, which overflows a
    core's L2; a group's fit. A group whose runs are all over skips its updates. The maths per
    seed is the same, but XLA compiles a batch of 2 and one of 20 into kernels that round some
    float32 results differently, so over hundreds of steps a run can take another course
    (measured: 17 of 20 runs identical over 500 steps, 20 seeds, groups of 2 against none)."""

    @property
    def config(self):
        return self.learner.config

    def state_axes(self):
        """vmap axes of `RunState`: everything per seed, `learner.step` shared if `shared_step`."""
        ls = LearnerState(*([0] * (len(LearnerState._fields) - 1)), step=None if self.shared_step else 0)
        return RunState(learner=ls, buffer=0, env=0)


# ----------------------------------------------------------------------------- the step
def env_transition(p: Protocol, env: EnvCarry, agent_action, expert_action, noise, reset_states):
    """The environment side of one step of one seed: swap, noise, physics, flags, episode end.

    `noise`: (2, act_dim), the step's scaled exploration noise as a float32 (hi, lo) pair.
    Returns `(env', row, log)`; `row` is the transition as `step_to_row` stores it.
    """
    low, high = jnp.asarray(p.learner.low, jnp.float32), jnp.asarray(p.learner.high, jnp.float32)
    f_demo = env.f_demo
    action = jnp.where(f_demo > 0, expert_action, agent_action)
    gain = exploration_gain(p.config.exploration_noise_form, p.config.exploration_noise)
    if gain != 1.0:  # in float32 as the loop has it, kept from fusing into the TwoSum's first add
        action = jax.lax.optimization_barrier(gain * action)
    executed = jnp.clip(add_f64_pair(action, noise[0], noise[1]), low, high)
    next_obs = cartpole_step(env.obs, executed)
    terminated = cartpole_failed(next_obs)
    truncated = env.t + 1 >= p.max_episode_steps
    last = terminated | truncated | (env.env_steps + 1 >= p.budget)
    f_demo_next = jnp.where(last, f_demo, supervisor_drives(next_obs, f_demo > 0, p.d_good).astype(jnp.int32))
    f32 = jnp.float32
    row = Batch(obs=env.obs, action=executed, r_task=jnp.asarray(R_TASK, f32), next_obs=next_obs,
                terminated=terminated.astype(f32), f_demo=f_demo.astype(f32), f_demo_next=f_demo_next.astype(f32))

    agent_run = jnp.where(f_demo == 0, env.agent_run + 1, 0)
    ep_max_run = jnp.maximum(env.ep_max_run, agent_run)
    env_steps = env.env_steps + 1
    success = env.success | (last & (ep_max_run >= p.success_len))
    done = success | (env_steps >= p.budget)
    # the next episode starts from the reset of `episode_seed(seed, e + 1)`
    n_resets = reset_states.shape[0]
    episode = env.episode + last.astype(jnp.int32)
    reset_obs = reset_states[jnp.minimum(episode, n_resets - 1)]
    new = EnvCarry(
        obs=jnp.where(last, reset_obs, next_obs),
        f_demo=jnp.where(last, supervisor_drives(reset_obs, jnp.zeros_like(last), p.d_good).astype(jnp.int32),
                         f_demo_next),
        t=jnp.where(last, 0, env.t + 1),
        episode=episode, env_steps=env_steps, supervised_steps=env.supervised_steps + f_demo,
        agent_run=jnp.where(last, 0, agent_run), ep_max_run=jnp.where(last, 0, ep_max_run),
        success=success, done=done,
        reset_overflow=env.reset_overflow | (last & ~done & (episode >= n_resets)),
        finite=env.finite,
    )
    active = ~env.done
    new = jax.tree.map(lambda n, o: jnp.where(active, n, o), new, env)
    return new, row, StepLog(active=active, f_demo=f_demo.astype(jnp.int8), last=last & active)


def add_f64_pair(a, hi, lo):
    """`float32(a + (hi + lo))` as NumPy rounds it in float64: `a` plus a float64 value held as a
    float32 pair (Knuth's TwoSum). The loop adds its float64 noise to the float32 action in
    float64; a plain float32 sum differs by an ulp now and then, and the cart-pole under the
    expert amplifies such ulps into a different episode length within a few hundred steps."""
    bar = jax.lax.optimization_barrier  # keeps XLA's simplifier from cancelling the TwoSum terms
    s = bar(a + hi)
    bb = bar(s - a)
    err = bar((a - (s - bb)) + (hi - bb))
    return s + (err + lo)


def buffer_add_masked(buf: ReplayBuffer, row: Batch, active) -> ReplayBuffer:
    """`buffer_add`, or no change at all where `active` is False.

    A frozen run writes its own row at `ptr` back (a no-op) instead of selecting between two
    whole memories every step; only the small index fields are selected.
    """
    row = jax.tree.map(lambda r, a: jnp.where(active, jnp.asarray(r, a.dtype), a[buf.ptr]), row, buf.data)
    new = buffer_add(buf, row)
    keep = lambda n, o: jnp.where(active, n, o)  # noqa: E731
    return new._replace(size=keep(new.size, buf.size), ptr=keep(new.ptr, buf.ptr),
                        demo_idx=keep(new.demo_idx, buf.demo_idx),
                        demo_size=keep(new.demo_size, buf.demo_size), demo_ptr=keep(new.demo_ptr, buf.demo_ptr))


def seed_step(p: Protocol, run: RunState, g, live, noise, reset_states, base_key, expert_params):
    """One environment step of one seed plus the U/S learner updates that follow it.

    `g` is the global step, shared by every live run (all step in lockstep); `live` (shared) is
    False once every run is over, so the shared update counter stops with the last run; `base_key`
    is the seed's `PRNGKey(seed)`, so `fold_in(base_key, g)` is `seeding.train_key(seed, g)`.
    """
    learner, c = p.learner, p.config
    low, high = jnp.asarray(learner.low, jnp.float32), jnp.asarray(learner.high, jnp.float32)
    agent_action = jnp.clip(learner.pi(run.learner.actor, run.env.obs), low, high)
    expert_action = jnp.clip(p.expert.apply(expert_params, run.env.obs), low, high)
    env, row, log = env_transition(p, run.env, agent_action, expert_action, noise, reset_states)
    active = log.active
    buffer = buffer_add_masked(run.buffer, row, active)

    n = c.updates_per_step
    state = run.learner
    if n > 0:
        # == `buffer.size >= batch_size` of `add_and_train` for every live run (size is g + 1),
        # but unbatched, so the cond stays a branch
        ready = (g + 1 >= c.batch_size) & live
        key = jax.random.fold_in(base_key, g)
        trained, metrics = jax.lax.cond(ready, lambda s: learner.train(s, buffer, key, n),
                                        lambda s: (s, learner.zero_metrics()), state)
        finite = jnp.all(jnp.stack([jnp.isfinite(v) for v in metrics.values()]))
        env = env._replace(finite=env.finite & (finite | ~active))
        state = jax.tree.map(lambda a, b: jnp.where(active, a, b), trained, state)
        if p.shared_step:
            state = state._replace(step=trained.step)
    return RunState(state, buffer, env), log


@functools.partial(jax.jit, static_argnums=0, donate_argnums=1)
def run_chunk(p: Protocol, run: RunState, gs, noise, reset_states, base_keys, expert_params):
    """`len(gs)` environment steps of every seed: `lax.scan` over steps of `vmap` over seeds.

    `gs`: (n,) global steps; `noise`: (n, seeds, 2, act_dim) (`noise_tables`);
    `reset_states`: (seeds, episodes, obs_dim).
    Returns the new state and a `StepLog` of shape (n, seeds). With `shared_step`, the state's
    `learner.step` is that of the runs still going (see `own_steps` for each run's own).
    """
    axes = p.state_axes()
    step = jax.vmap(functools.partial(seed_step, p), in_axes=(axes, None, None, 0, 0, 0, None), out_axes=(axes, 0))

    def chunk(run, noise, reset_states, base_keys):
        def body(run, xs):
            g, nz = xs
            return step(run, g, ~jnp.all(run.env.done), nz, reset_states, base_keys, expert_params)

        return jax.lax.scan(body, run, (gs, noise))

    n = run.env.done.shape[0]
    g = group_size(n, p.seed_group)
    if g == n:
        return chunk(run, noise, reset_states, base_keys)
    # (seeds, ...) -> (groups, g, ...); the shared update counter goes to every group and comes
    # back as the largest: a group's counter stops once its own runs are over, the others' go on
    shared = run.learner.step if p.shared_step else None
    if p.shared_step:
        run = run._replace(learner=run.learner._replace(step=jnp.zeros((n,), shared.dtype)))
    split = lambda x, axis=0: jnp.moveaxis(  # noqa: E731
        x.reshape(x.shape[:axis] + (n // g, g) + x.shape[axis + 1:]), axis, 0)

    def one(xs):
        grp, nz, rs, bk = xs
        if p.shared_step:
            grp = grp._replace(learner=grp.learner._replace(step=shared))
        out, log = chunk(grp, nz, rs, bk)
        if p.shared_step:
            out = out._replace(learner=out.learner._replace(step=jnp.broadcast_to(out.learner.step, (g,))))
        return out, log

    out, log = jax.lax.map(one, (jax.tree.map(split, run), split(noise, 1), split(reset_states), split(base_keys)))
    out = jax.tree.map(lambda x: x.reshape((n,) + x.shape[2:]), out)
    if p.shared_step:
        out = out._replace(learner=out.learner._replace(step=jnp.max(out.learner.step)))
    # (groups, steps, g) -> (steps, seeds)
    return out, jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1).reshape((x.shape[1], n)), log)


def group_size(n: int, seed_group: int) -> int:
    """The seeds per group for a batch of `n`: the largest divisor of `n` between 2 and
    `seed_group`, else all `n` (no group of one: XLA computes a batch of one another way)."""
    if seed_group <= 0 or seed_group >= n:
        return n
    return max([d for d in range(2, seed_group + 1) if n % d == 0], default=n)


def own_steps(p: Protocol, env_steps) -> np.ndarray:
    """Each run's own update counter (`LearnerState.step` of `reil train`) from its env steps:
    U/S updates after every step from the one that fills the first minibatch on."""
    c = p.config
    return (c.updates_per_step * np.maximum(np.asarray(env_steps) - c.batch_size + 1, 0)).astype(np.int32)


# ----------------------------------------------------------------------------- host side
def reset_state(seed: int, episode: int) -> np.ndarray:
    """What `env.reset(seed=episode_seed(seed, episode))` returns for the continuous cart-pole."""
    from gymnasium.utils import seeding as gym_seeding

    rng, _ = gym_seeding.np_random(episode_seed(seed, episode))
    return rng.uniform(-RESET_BOUND, RESET_BOUND, size=(4,)).astype(np.float32)


def reset_table(seeds, n_episodes: int) -> np.ndarray:
    """(seeds, n_episodes, 4) reset states."""
    return np.stack([np.stack([reset_state(s, e) for e in range(n_episodes)]) for s in seeds])


def default_reset_count(budget: int) -> int:
    # a failing episode lasts at least ~7 steps (30 N from upright to 15 degrees), so budget // 6
    # episodes cannot run out; the step flags `reset_overflow` if it ever did
    return budget // 6 + 2


def init_runs(p: Protocol, seeds) -> RunState:
    """Every seed's initial state: `learner.init(PRNGKey(seed))`, an empty memory, episode 0's reset."""
    learner, c = p.learner, p.config
    keys = jnp.stack([learner_key(int(s)) for s in seeds])
    # `init` aliases the targets to the online networks; the chunk donates its state, so copy
    states = jax.tree.map(lambda x: jnp.array(x, copy=True), jax.jit(jax.vmap(learner.init))(keys))
    if p.shared_step:
        states = states._replace(step=states.step[0])
    cap = min(c.buffer_capacity, p.budget)  # never wraps either way: same sampling as the single run
    one = buffer_init(cap, learner.obs_dim, learner.act_dim)
    buffers = jax.tree.map(lambda x: jnp.repeat(x[None], len(seeds), axis=0), one)
    obs0 = jnp.asarray(np.stack([reset_state(int(s), 0) for s in seeds]))
    n = len(seeds)
    zi = lambda: jnp.zeros((n,), jnp.int32)  # noqa: E731 - distinct arrays: the chunk donates them
    zb = lambda: jnp.zeros((n,), bool)  # noqa: E731
    f_demo0 = supervisor_drives(obs0, zb(), p.d_good).astype(jnp.int32)
    env = EnvCarry(obs=obs0, f_demo=f_demo0, t=zi(), episode=zi(), env_steps=zi(), supervised_steps=zi(),
                   agent_run=zi(), ep_max_run=zi(), success=zb(), done=zb(),
                   reset_overflow=zb(), finite=jnp.ones((n,), bool))
    return RunState(states, buffers, env)


def noise_tables(p: Protocol, seeds, pad_to: int) -> np.ndarray:
    """(steps, seeds, 2, act_dim): the exploration noise of each step as `run_episode` adds it,
    `exploration_offset` of `noise_table(...)` in float64, split into a float32 (hi, lo) pair;
    zero-padded to `pad_to` steps."""
    act_dim, c = p.learner.act_dim, p.config
    out = np.zeros((pad_to, len(seeds), 2, act_dim), np.float32)
    for i, s in enumerate(seeds):
        x = exploration_offset(c.exploration_noise_form, c.exploration_noise, p.learner.low, p.learner.high,
                               noise_table(int(s), 0, p.budget, act_dim))  # float64
        hi = x.astype(np.float32)
        out[:p.budget, i, 0], out[:p.budget, i, 1] = hi, (x - hi).astype(np.float32)
    return out


def episodes_from_logs(log: StepLog) -> list[dict]:
    """Per seed: episode lengths and supervised steps per episode, from (steps, seeds) logs."""
    active, f_demo, last = (np.asarray(x) for x in log)
    out = []
    for s in range(active.shape[1]):
        a = active[:, s]
        f, ends = f_demo[a, s].astype(np.int64), np.flatnonzero(last[a, s])
        bounds = np.concatenate([[0], ends + 1])
        lengths = np.diff(bounds)
        sup = np.add.reduceat(f, bounds[:-1]) if len(lengths) else np.zeros(0, np.int64)
        out.append({"lengths": lengths.tolist(), "supervised": sup.tolist(),
                    "f_demo": [f[b:e] for b, e in zip(bounds[:-1], bounds[1:])]})
    return out
