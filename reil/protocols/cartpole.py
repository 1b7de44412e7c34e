"""The CartPole online protocol (SPEC 3) as one JAX engine: `reil train cartpole` runs it for one
seed, `reil bench cartpole` `vmap`s it over many. Same seed, budget and config: same run.

`seed_step` is one environment step of one seed - what `reil.interaction.loop.run_episode` and
`OnlineLearner.observe` do in Python for Python supervisors, people and robots - written over an
explicit `RunState`:

    f_demo_t decided once (on the reset obs, later as f_demo_next of the previous step)
    a_t = expert(s_t) if f_demo_t else clip(pi(s_t));  executed = clip(gain * a_t + offset(noise_g))
    s_{t+1} = cartpole_step(s_t, executed);  terminated = cartpole_failed(s_{t+1})
    last = terminated or t + 1 >= 3000 (TimeLimit) or g + 1 >= budget
    f_demo_next = f_demo_t if last else supervisor_drives(s_{t+1}, f_demo_t)
    row -> replay memory; then, once it holds a minibatch, learner.train(..., train_key(seed, g), U/S)

The physics, the `D_good` rule, the replay memory and the learner update are the project's own
(`reil.envs.cartpole`, `reil.supervisors.cartpole`, `reil.data.buffer`, `Learner.train`): only
the control flow of the Python loop is restated here, and `tests/test_bench_cartpole.py` checks it
against the loop step for step. `run_chunk` (pure: `RunState -> RunState, StepLog`) `jax.vmap`s the
step over seeds and `lax.scan`s it over environment steps; a run that is over (success or budget)
is masked: its state stays frozen while the others go on. `run_seeds` drives it from the host in
chunks (progress, early stop, a checkpoint hook); `train_run` is `reil train cartpole` on it.

Randomness is the single run's (`reil.interaction.seeding`): reset states of episode `e` from
`episode_seed(seed, e)` (drawn on the host, `reset_table`), noise row `g` of `noise_table`,
learner keys `fold_in(PRNGKey(seed), g)` and the initial state from `PRNGKey(seed)`.
"""
from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from reil.algorithms.flags import learner_f_demo_next
from reil.algorithms.reil import Learner, LearnerState
from reil.algorithms.takeover import takeover_near
from reil.data.buffer import Batch, ReplayBuffer, buffer_add, buffer_init
from reil.envs.cartpole import MAX_EPISODE_STEPS, R_TASK, RESET_BOUND, cartpole_failed, cartpole_step
from reil.interaction.loop import exploration_gain, exploration_offset
from reil.interaction.progress import ProgressBar
from reil.interaction.seeding import DEMO_EPISODE_OFFSET, episode_seed, learner_key, noise_table, pretrain_key
from reil.metrics.episode import mean_segment_threshold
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
    ep_agent_steps: jax.Array  # agent-controlled steps so far in this episode (`success_rule='mean_segment'`)
    ep_takeovers: jax.Array  # take-overs so far in this episode (ditto)
    asked_left: jax.Array  # supervisor steps still owed to an asked take-over (reil-ask)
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
    terminated: jax.Array  # ... by a fall (not the time limit or the budget)
    asked: jax.Array  # the agent asked for the take-over that starts on the next step (reil-ask)
    value: jax.Array  # float32 `min_i Q_i(s_t, pi(s_t))` before the step's updates (0 without a critic)
    metrics: dict  # the learner metrics of the updates after the step (zeros before the first)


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
    demo: bool = False
    """The `-pretrained` variants' demonstration phase: the supervisor drives every step (as
    `AlwaysInControl` in the Python loop) and the learner does not update."""
    seed_group: int = 0
    """Seeds vmapped together; a chunk runs its groups one after the other (`lax.map`), 0: all
    in one group. The maths per seed is the same, but XLA compiles a batch of 2 and one of 20
    into kernels that round some float32 results differently, so over hundreds of steps a run
    can take another course (measured: 17 of 20 runs identical over 500 steps, 20 seeds, groups
    of 2 against none). Groups of 1 compute every seed with the kernels of a one-seed run, so a
    run in a batch is the run alone (`reil bench cartpole`'s default, `tests/test_runs.py`).
    A group whose runs are all over skips its updates."""

    @property
    def config(self):
        return self.learner.config

    def state_axes(self):
        """vmap axes of `RunState`: everything per seed, `learner.step` shared if `shared_step`."""
        ls = LearnerState(*([0] * (len(LearnerState._fields) - 1)), step=None if self.shared_step else 0)
        return RunState(learner=ls, buffer=0, env=0)


# ----------------------------------------------------------------------------- the step
def env_transition(p: Protocol, env: EnvCarry, agent_action, expert_action, noise, reset_states, asks=None):
    """The environment side of one step of one seed: swap, noise, physics, flags, episode end.

    `noise`: (2, act_dim), the step's scaled exploration noise as a float32 (hi, lo) pair.
    `asks(obs)`: reil-ask's predictor, whether the agent would ask for a take-over in `obs`.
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
    rule_next = drives(p, next_obs, f_demo > 0)
    asked, asked_left = jnp.zeros((), bool), env.asked_left
    if asks is not None and not p.demo:
        # reil-ask: the agent, driving, asks where the critic sees a take-over near and the rule
        # would not take over anyway; the supervisor then drives `ask_steps` steps before its
        # own rule applies again
        owed = env.asked_left > 0
        asked = (f_demo == 0) & (rule_next == 0) & asks(next_obs)
        rule_next = jnp.where(owed | asked, 1, rule_next)
        asked_left = jnp.where(asked, p.config.ask_steps - 1, jnp.where(owed, env.asked_left - 1, 0))
    f_demo_next = jnp.where(last, f_demo, rule_next)
    f32 = jnp.float32
    r_task, stored_terminal = jnp.asarray(R_TASK, f32), terminated
    if p.config.time_limit == "terminal":  # the authors' env.py: the 3000th step is terminal, reward 1 - 0.95
        limit = truncated & ~terminated
        r_task = jnp.where(limit, jnp.asarray(R_TASK * (1.0 - AUTHORS_ENV_GAMMA), f32), r_task)
        stored_terminal = terminated | limit
    # `ask_cut=False`: the learner sees an asked take-over's first step as the agent's, so no cut
    seen_next = learner_f_demo_next(f_demo_next, (asked & ~last).astype(f_demo_next.dtype), p.config.ask_cut)
    row = Batch(obs=env.obs, action=executed, r_task=r_task, next_obs=next_obs, terminated=stored_terminal.astype(f32),
                f_demo=f_demo.astype(f32), f_demo_next=seen_next.astype(f32))

    agent_run = jnp.where(f_demo == 0, env.agent_run + 1, 0)
    ep_max_run = jnp.maximum(env.ep_max_run, agent_run)
    ep_agent_steps = env.ep_agent_steps + (f_demo == 0)
    ep_takeovers = env.ep_takeovers + ((f_demo == 0) & (f_demo_next > 0))  # f_demo_next == f_demo on a last step
    env_steps = env.env_steps + 1
    if p.config.success_rule == "mean_segment":
        # the authors' `avg_agn >= 2900` (of 3000): agent steps per segment, a segment ending at
        # each take-over and at the episode's end
        ep_success = ep_agent_steps >= mean_segment_threshold(p.success_len) * (ep_takeovers + 1)
    else:
        ep_success = ep_max_run >= p.success_len
    success = env.success | (last & ep_success)
    done = success | (env_steps >= p.budget)
    # the next episode starts from the reset of `episode_seed(seed, e + 1)`
    n_resets = reset_states.shape[0]
    episode = env.episode + last.astype(jnp.int32)
    reset_obs = reset_states[jnp.minimum(episode, n_resets - 1)]
    new = EnvCarry(
        obs=jnp.where(last, reset_obs, next_obs),
        f_demo=jnp.where(last, drives(p, reset_obs, jnp.zeros_like(last)), f_demo_next),
        t=jnp.where(last, 0, env.t + 1),
        episode=episode, env_steps=env_steps, supervised_steps=env.supervised_steps + f_demo,
        agent_run=jnp.where(last, 0, agent_run), ep_max_run=jnp.where(last, 0, ep_max_run),
        ep_agent_steps=jnp.where(last, 0, ep_agent_steps), ep_takeovers=jnp.where(last, 0, ep_takeovers),
        asked_left=jnp.where(last, 0, asked_left),
        success=success, done=done,
        reset_overflow=env.reset_overflow | (last & ~done & (episode >= n_resets)),
        finite=env.finite,
    )
    active = ~env.done
    new = jax.tree.map(lambda n, o: jnp.where(active, n, o), new, env)
    return new, row, StepLog(active=active, f_demo=f_demo.astype(jnp.int8), last=last & active,
                             terminated=terminated & active, asked=asked & ~last & active,
                             value=jnp.zeros((), jnp.float32), metrics={})


AUTHORS_ENV_GAMMA = 0.95  # iil-cartpole env.py:4, the reward of its terminal time-limit step is 1 - gamma


def drives(p: Protocol, obs, driving):
    """`f_demo` of a step whose state is `obs` (int32): the supervisor's rule, or always in a demo."""
    if p.demo:
        return jnp.ones(jnp.shape(driving), jnp.int32)
    return supervisor_drives(obs, driving, p.d_good).astype(jnp.int32)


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
    asks = None
    if c.ask_within:
        asks = lambda obs: takeover_near(learner.value(run.learner, obs[None])[0], c.gamma, c.ask_within,  # noqa: E731
                                         c.r_task_min)
    env, row, log = env_transition(p, run.env, agent_action, expert_action, noise, reset_states, asks)
    if c.critic:  # the predictor's reading of every step, for its precision and recall
        log = log._replace(value=learner.value(run.learner, run.env.obs[None])[0])
    active = log.active
    buffer = buffer_add_masked(run.buffer, row, active)

    n = 0 if p.demo else c.updates_per_step
    state = run.learner
    metrics = learner.zero_metrics()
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
    # a finished run's updates are computed and dropped (or skipped, in a seed group of finished runs)
    metrics = {k: jnp.where(active, v, 0.0) for k, v in metrics.items()}
    return RunState(state, buffer, env), log._replace(metrics=metrics)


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
    """The seeds per group for a batch of `n`: 1 for `seed_group == 1` (every seed computed as
    it is alone), else the largest divisor of `n` between 2 and `seed_group`, else all `n`."""
    if seed_group <= 0 or seed_group >= n:
        return n
    if seed_group == 1:
        return 1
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


def reset_table(seeds, n_episodes: int, first_episode: int = 0) -> np.ndarray:
    """(seeds, n_episodes, 4) reset states of episodes `first_episode ..`."""
    return np.stack([np.stack([reset_state(s, first_episode + e) for e in range(n_episodes)]) for s in seeds])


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
    # the memory of `reil train`'s layout (so evaluation, teleop and `load_policy` read the same
    # checkpoint); its capacity only sets array sizes: sampling reads the filled part
    one = buffer_init(c.buffer_capacity, learner.obs_dim, learner.act_dim)
    buffers = jax.tree.map(lambda x: jnp.repeat(x[None], len(seeds), axis=0), one)
    return RunState(states, buffers, fresh_env(p, np.stack([reset_state(int(s), 0) for s in seeds])))


def fresh_env(p: Protocol, obs0, env_steps=None, supervised_steps=None) -> EnvCarry:
    """The carry of a run's first step from its first reset state `obs0` (seeds, obs_dim); the
    counters start at `env_steps` / `supervised_steps` (after a demonstration phase) or 0."""
    obs0 = jnp.asarray(obs0)
    n = obs0.shape[0]
    zi = lambda: jnp.zeros((n,), jnp.int32)  # noqa: E731 - distinct arrays: the chunk donates them
    zb = lambda: jnp.zeros((n,), bool)  # noqa: E731
    count = lambda x: zi() if x is None else jnp.asarray(np.broadcast_to(x, (n,)), jnp.int32)  # noqa: E731
    return EnvCarry(obs=obs0, f_demo=drives(p, obs0, zb()), t=zi(), episode=zi(), env_steps=count(env_steps),
                    supervised_steps=count(supervised_steps), agent_run=zi(), ep_max_run=zi(), ep_agent_steps=zi(),
                    ep_takeovers=zi(), asked_left=zi(), success=zb(),
                    done=zb(), reset_overflow=zb(), finite=jnp.ones((n,), bool))


def noise_tables(p: Protocol, seeds, pad_to: int, start: int = 0) -> np.ndarray:
    """(steps, seeds, 2, act_dim): the exploration noise of global steps `start .. budget-1` as
    `run_episode` adds it, `exploration_offset` of `noise_table(...)` in float64, split into a
    float32 (hi, lo) pair; zero-padded to `pad_to` steps."""
    act_dim, c = p.learner.act_dim, p.config
    n = p.budget - start
    out = np.zeros((pad_to, len(seeds), 2, act_dim), np.float32)
    for i, s in enumerate(seeds):
        x = exploration_offset(c.exploration_noise_form, c.exploration_noise, p.learner.low, p.learner.high,
                               noise_table(int(s), start, n, act_dim))  # float64
        hi = x.astype(np.float32)
        out[:n, i, 0], out[:n, i, 1] = hi, (x - hi).astype(np.float32)
    return out


def episodes_from_logs(log: StepLog) -> list[dict]:
    """Per seed: episode lengths and supervised steps per episode, from (steps, seeds) logs."""
    active, f_demo, last = np.asarray(log.active), np.asarray(log.f_demo), np.asarray(log.last)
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


# ----------------------------------------------------------------------------- the protocol
def make_protocol(config, budget: int, *, success_len: int = SUCCESS_LEN, d_good=None, expert=None,
                  shared_step: bool = True, seed_group: int = 0) -> tuple[Protocol, dict]:
    """The static protocol of `config` and the expert's parameters (default: the shipped expert)."""
    from reil.models.policy import load_policy
    from reil.supervisors.cartpole import expert_path

    if config.epochs_per_episode:
        raise ValueError(f"{config.algo}: updates between episodes (epochs_per_episode) are not part of the "
                         "CartPole protocol (the paper's protocol updates after every step)")
    if budget < 1:
        raise ValueError(f"budget must be >= 1 environment step, got {budget}")
    if success_len < 1:
        raise ValueError(f"success_len must be >= 1, got {success_len}")
    if seed_group < 0:
        raise ValueError(f"seed_group must be >= 0, got {seed_group}")
    if config.pretrain_demo_steps >= budget:
        raise ValueError(f"budget ({budget}) must exceed the demonstration steps ({config.pretrain_demo_steps})")
    params, meta, _ = load_policy(expert if expert is not None else expert_path())
    learner = Learner(config, obs_dim=4, act_dim=1, low=(-1.0,), high=(1.0,))
    return Protocol(learner, ExpertSpec.from_meta(meta), budget, success_len=success_len,
                    d_good=SPEC_D_GOOD if d_good is None else d_good, shared_step=shared_step,
                    seed_group=seed_group), jax.tree.map(jnp.asarray, params)


def demonstrate(p: Protocol, run: RunState, seeds, expert_params) -> RunState:
    """The `-pretrained` variants' start: `pretrain_demo_steps` whole-task supervisor steps into
    the memory, then `pretrain_updates` BC updates on them; the online phase then starts from
    episode 0 with the demonstration steps counted as environment and supervised steps (the
    Python loop's `reil.interaction.train._pretrain`, with its resets and noise)."""
    c = p.config
    n = c.pretrain_demo_steps
    if n == 0:
        return run
    demo = dataclasses.replace(p, demo=True, budget=n)
    # the demonstrations' streams: resets `demo_episode_seed`, noise of seed `seed + DEMO_EPISODE_OFFSET`
    resets = jnp.asarray(reset_table(seeds, default_reset_count(n), first_episode=DEMO_EPISODE_OFFSET))
    noise = jnp.asarray(noise_tables(demo, [s + DEMO_EPISODE_OFFSET for s in seeds], n))
    keys = jnp.stack([learner_key(int(s)) for s in seeds])
    start = run._replace(env=fresh_env(demo, np.asarray(resets[:, 0])))
    out, _ = run_chunk(demo, start, jnp.arange(n, dtype=jnp.int32), noise, resets, keys, expert_params)
    learner = out.learner
    if c.pretrain_updates:
        axes = p.state_axes().learner
        bc = jax.vmap(lambda st, buf, k: p.learner.pretrain_bc(st, buf, k, c.pretrain_updates)[0],
                      in_axes=(axes, 0, 0), out_axes=axes)
        learner = bc(learner, out.buffer, jnp.stack([pretrain_key(int(s)) for s in seeds]))
    obs0 = np.stack([reset_state(int(s), 0) for s in seeds])
    return RunState(learner, out.buffer, fresh_env(p, obs0, env_steps=n, supervised_steps=n))




class Chunk(NamedTuple):
    """What `run_seeds` hands its `on_chunk` hook after every compiled call."""

    index: int  # chunk number from the start of the online phase
    positions: np.ndarray  # the batch's seed positions (into `seeds`)
    run: RunState  # the batch's state after the chunk (on the device)
    log: StepLog  # (chunk, batch) NumPy


def run_seeds(p: Protocol, expert_params, seeds, *, chunk: int = 500, compact: bool = True, progress=None,
              on_chunk=None, start: tuple[int, RunState] | None = None, label: str = "") -> dict:
    """All `seeds` under `p` side by side, in chunks of `chunk` steps, until every run is over.

    `start`: `(chunks done, state)` of a run that stopped after a chunk (a resume; the batch must
    be whole: no run had been taken out). `on_chunk(Chunk)` runs after every chunk (checkpoints,
    metrics). Returns the per-seed carry (NumPy), the state and the whole per-step log.
    """
    seeds = [int(s) for s in seeds]
    t0 = time.perf_counter()
    if start is None:
        run = demonstrate(p, init_runs(p, seeds), seeds, expert_params)
        first = 0
    else:
        first, run = start
    g0 = p.config.pretrain_demo_steps  # the online phase's first global step (after any demonstrations)
    online = p.budget - g0
    chunk = max(1, min(chunk, online))
    n_chunks = -(-online // chunk)
    noise = noise_tables(p, seeds, n_chunks * chunk, start=g0)
    resets = jnp.asarray(reset_table(seeds, default_reset_count(p.budget)))
    base_keys = jnp.stack([learner_key(s) for s in seeds])
    t_setup = time.perf_counter() - t0

    # `idx`: the original seed positions in the current batch. Between chunks, once at most half
    # the batch is still running, the batch shrinks to the next power of two that holds the live
    # runs (finished runs leave with their frozen state): per-seed cost is compute-bound, so a
    # straggler no longer pays for the finished ones. One compile per batch size.
    idx = np.arange(len(seeds))
    compiled, t_compile = {}, 0.0
    left: dict = {}  # seed position -> final RunState (NumPy) of runs taken out of the batch

    def args(i):
        g = g0 + i * chunk
        return (jnp.arange(g, g + chunk, dtype=jnp.int32), jnp.asarray(noise[i * chunk:(i + 1) * chunk][:, idx]),
                resets[idx], base_keys[idx], expert_params)

    chunk_logs, finish_time = [], np.full(len(seeds), np.nan)
    t0 = time.perf_counter()
    for i in range(first, n_chunks):
        if bool(np.all(np.asarray(run.env.done))):
            break
        if len(idx) not in compiled:
            tc = time.perf_counter()
            compiled[len(idx)] = run_chunk.lower(p, run, *args(i)).compile()
            t_compile += time.perf_counter() - tc
        run, log = compiled[len(idx)](run, *args(i))
        log = jax.tree.map(np.asarray, log)
        chunk_logs.append((idx, log))
        if on_chunk is not None:
            on_chunk(Chunk(i, idx, run, log))
        done = np.asarray(run.env.done)
        now = time.perf_counter() - t0 - t_compile
        finish_time[idx[np.isnan(finish_time[idx]) & done]] = now
        if progress is not None:
            progress(label, min(g0 + (i + 1) * chunk, p.budget), int(np.sum(~np.isnan(finish_time))), len(seeds))
        if done.all():
            break
        target = 1 << int(np.ceil(np.log2((~done).sum())))
        if compact and target < len(idx):
            keep = np.concatenate([np.flatnonzero(~done), np.flatnonzero(done)[:target - int((~done).sum())]])
            for j in np.setdiff1d(np.arange(len(idx)), keep):
                left[int(idx[j])] = _row(run, j)
            run = _take(run, keep)
            idx = idx[keep]
    for j, k in enumerate(idx):
        left[int(k)] = _row(run, j)
    run = jax.tree.map(lambda *xs: np.stack(xs), *[left[k] for k in range(len(seeds))])
    env = jax.tree.map(np.asarray, run.env)
    if env.reset_overflow.any():
        raise RuntimeError(f"{label}: more episodes than precomputed reset states; raise default_reset_count")
    n_steps = sum(lg.active.shape[0] for _, lg in chunk_logs)
    full = jax.tree.map(lambda x: np.zeros((n_steps, len(seeds)) + x.shape[2:], x.dtype), chunk_logs[0][1]) \
        if chunk_logs else None
    row = 0
    for ix, lg in chunk_logs:
        jax.tree.map(lambda f, part: f.__setitem__((slice(row, row + part.shape[0]), ix), part), full, lg)
        row += lg.active.shape[0]
    return {"env": env, "state": run, "log": full, "finish_time": finish_time, "setup_s": t_setup,
            "compile_s": t_compile, "run_s": time.perf_counter() - t0 - t_compile,
            "steps_run": int(min(g0 + len(chunk_logs) * chunk, p.budget)), "batch_sizes": sorted(compiled, reverse=True)}


def _row(run, j):
    """One run's state as NumPy (a shared scalar `learner.step` is copied as it is)."""
    return jax.tree.map(lambda x: np.asarray(x)[j] if np.ndim(x) > 0 else np.asarray(x), run)


def _take(run, keep):
    """Rows `keep` of every per-seed array (a shared scalar `learner.step` stays as it is)."""
    sel = jnp.asarray(keep)
    return jax.tree.map(lambda x: x[sel] if x.ndim > 0 else x, run)


# ----------------------------------------------------------------------------- `reil train cartpole`
def train_run(rd, *, progress: bool = True, expert=None, stop_after_chunks: int | None = None,
              chunk: int = 500) -> dict:
    """Run (or continue) the CartPole run of `rd` on the engine, one seed: what `reil bench
    cartpole --seeds 1 --first-seed SEED` computes, with the run directory of every `reil train`.

    After every chunk of `chunk` steps: a metrics row and TensorBoard scalars per episode that
    ended in it, then the atomic checkpoint (learner, memory, the carry and the unfinished
    episode); `--resume` continues from the last chunk exactly. A NaN loss stops the run and
    keeps the last good checkpoint. `stop_after_chunks` stops early (tests, a planned stop).
    """
    from reil.algorithms.config import ReILConfig
    from reil.interaction.online import TrainingDiverged
    from reil.supervisors.cartpole import make_d_good, resolve_expert

    run = rd.run
    task = get_task(run["task"])
    config = ReILConfig.from_dict(run["config"])
    seed, budget = int(run["seed"]), int(run["budget"])
    record = run.get("supervisor")
    d_good = make_d_good(record["d_good"], record["handback"]) if record else None
    p, expert_params = make_protocol(config, budget, success_len=int(run.get("success_len", task.success_len)),
                                     d_good=d_good, expert=resolve_expert(record, expert))
    book = _Book(rd, p, seed)
    start = book.resume()
    bar = _Bar(budget, progress, book.counters)
    try:
        res = run_seeds(p, expert_params, [seed], chunk=chunk, start=start,
                        on_chunk=lambda ch: (book.chunk_done(ch, chunk), bar.update(book.counters),
                                             _stop_if(stop_after_chunks, ch.index + 1 - (start or (0,))[0])))
    except TrainingDiverged as e:
        raise TrainingDiverged(f"{e}; training stopped, the last good checkpoint (after {book.counters['episodes']} "
                               f"episodes) is kept in {rd.checkpoint_path}") from None
    except _Stop:
        res = None
    finally:
        bar.close()
        rd.close()
    c = book.counters
    finished = res is not None
    summary = {"task": run["task"], "algo": run["algo"], "seed": seed, "success": c["success"],
               "supervised_steps": c["supervised_steps"], "env_steps": c["env_steps"], "episodes": c["episodes"],
               "wall_time_s": round(c["wall_time_s"], 3), "finished": finished}
    if finished:
        rd.write_summary(summary)
    return summary


class _Stop(Exception):
    pass


def _stop_if(limit, chunks_run):
    if limit is not None and chunks_run >= limit:
        raise _Stop


class _Book:
    """A `reil train cartpole` run's bookkeeping between chunks: counters, the unfinished
    episode's `f_demo`, metrics rows, TensorBoard, checkpoints (the layout of the Python loop's
    `(LearnerState, ReplayBuffer)`, so evaluation, teleop and `load_policy` read it too)."""

    def __init__(self, rd, p: Protocol, seed: int):
        from reil.metrics.episode import cartpole_success

        self.rd, self.p, self.seed = rd, p, seed
        self.success = cartpole_success
        pre = p.config.pretrain_demo_steps
        self.counters = {"episodes": 0, "env_steps": pre, "supervised_steps": pre, "wall_time_s": 0.0,
                         "success": False, "pretrain_steps": pre, "chunks": 0, "partial": [], "carry": None}
        self.t0 = time.perf_counter()

    def template(self) -> RunState:
        return init_runs(self.p, [self.seed])

    def resume(self):
        """`(chunks done, state)` from the checkpoint, or None for a fresh run."""
        rd = self.rd
        if not rd.checkpoint_path.exists():
            rd.reconcile(None)
            return None
        tmpl = self.template()
        one = lambda tree: jax.tree.map(lambda x: x[0] if x.ndim else x, tree)  # noqa: E731
        (learner, buffer), counters = rd.load_checkpoint((one(tmpl.learner), one(tmpl.buffer)))
        if counters.get("carry") is None:
            raise ValueError(f"{rd.path}: this checkpoint was not written by the CartPole engine of `reil train` "
                             "(an older reil, or `reil teleop`/`reil record`); start a new run")
        self.counters = counters
        self.t0 = time.perf_counter() - counters["wall_time_s"]
        rd.reconcile(counters)  # rows and scalars written after the checkpoint go
        many = lambda tree, like: jax.tree.map(  # noqa: E731
            lambda x, t: jnp.asarray(x)[None] if t.ndim else jnp.asarray(x), tree, like)
        # a carry field that an earlier reil did not write (the episode counters of
        # `success_rule='mean_segment'`) starts from the template's zero
        saved = counters["carry"]
        carry = EnvCarry(**{k: jnp.asarray(np.asarray(saved[k])[None], getattr(tmpl.env, k).dtype) if k in saved
                            else getattr(tmpl.env, k) for k in EnvCarry._fields})
        return counters["chunks"], RunState(many(learner, tmpl.learner), many(buffer, tmpl.buffer), carry)

    def chunk_done(self, ch: Chunk, chunk: int) -> None:
        from reil.interaction.online import TrainingDiverged
        from reil.interaction.train import episode_row, log_episode

        env = jax.tree.map(lambda x: np.asarray(x)[0], ch.run.env)
        if not bool(env.finite):
            raise TrainingDiverged(f"a loss became NaN/inf in environment steps {self.p.config.pretrain_demo_steps + ch.index * chunk}"
                                   f"..{int(env.env_steps) - 1}")
        c, rd, log = self.counters, self.rd, ch.log
        now = time.perf_counter() - self.t0
        active = np.flatnonzero(log.active[:, 0])
        t_prev = c["wall_time_s"]
        for k, t in enumerate(active):
            c["partial"].append(int(log.f_demo[t, 0]))
            if not log.last[t, 0]:
                continue
            f_demo = np.asarray(c["partial"], np.int64)
            c["partial"] = []
            length, sup = int(f_demo.size), int(f_demo.sum())
            c["episodes"] += 1
            c["env_steps"] += length
            c["supervised_steps"] += sup
            c["success"] = c["success"] or self.success(f_demo, self.p.success_len, self.p.config.success_rule)
            metrics = {m: float(v[t, 0]) for m, v in log.metrics.items()}
            row = episode_row(c, f_demo, index=c["episodes"] - 1, terminated=bool(log.terminated[t, 0]),
                              cut=not log.terminated[t, 0] and length < self.p.max_episode_steps,
                              wall_time_s=round(t_prev + (now - t_prev) * (k + 1) / len(active), 3), metrics=metrics)
            log_episode(rd, row, metrics, c)
        c["wall_time_s"] = now
        c["chunks"] = ch.index + 1
        c["carry"] = {k: np.asarray(v).tolist() for k, v in env._asdict().items()}
        one = lambda x: x[0] if x.ndim else x  # noqa: E731
        rd.flush()  # the chunk's scalars are on disk before the checkpoint that covers them
        rd.save_checkpoint((jax.tree.map(one, ch.run.learner), jax.tree.map(one, ch.run.buffer)), c)


class _Bar:
    """The run's bar over the environment-step budget, moved after every chunk."""

    def __init__(self, total: int, enabled: bool, counters: dict):
        # the first chunk compiles the engine (10-30 s on a laptop core) before any step moves
        self.bar = ProgressBar(total, "env steps", enabled=enabled, completed=_steps(counters),
                               description="compiling the learner")

    def update(self, c: dict) -> None:
        self.bar.update(_steps(c), f"episode {c['episodes']} | supervised {c['supervised_steps']}")

    def close(self) -> None:
        self.bar.close()


def _steps(c: dict) -> int:
    return c["env_steps"] + len(c["partial"])
