"""Online learning inside the interaction loop: store each final step, run U/S updates.

`OnlineLearner` owns the explicit learner state and the replay memory and exposes the acting
policy the loop calls; the store-and-update of one step is one compiled call (`add_and_train`),
with the replay memory donated so it is updated in place rather than copied every step. With
`ask_within > 0` (reil-ask) it also gives the loop the agent's asking (`OnlineLearner.asking`).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from reil.algorithms.flags import learner_f_demo_next
from reil.algorithms.reil import Learner, LearnerState
from reil.algorithms.takeover import takeover_near
from reil.data.buffer import Batch, ReplayBuffer, buffer_add, buffer_init
from reil.interaction.loop import Asking, Step
from reil.interaction.seeding import learner_key, pretrain_key, train_key


class TrainingDiverged(RuntimeError):
    """A loss became NaN or infinite; the last good checkpoint is kept."""


@functools.partial(jax.jit, static_argnums=(0, 5), donate_argnums=(2,))
def add_and_train(learner: Learner, state: LearnerState, buffer: ReplayBuffer, row: Batch, key, n_updates: int):
    """Append one transition, then `n_updates` updates once the memory holds a minibatch.

    Returns `(state, buffer, metrics, finite)`; `finite` is False if any loss was NaN/inf.
    """
    buffer = buffer_add(buffer, row)
    ready = buffer.size >= learner.config.batch_size

    def train(st):
        return learner.train(st, buffer, key, n_updates)

    def skip(st):
        return st, learner.zero_metrics()

    state, metrics = jax.lax.cond(ready, train, skip, state)
    finite = jnp.all(jnp.stack([jnp.isfinite(v) for v in metrics.values()]))
    return state, buffer, metrics, finite


def step_to_row(step: Step, ask_cut: bool = True) -> Batch:
    """The transition the replay memory stores. `ask_cut=False` (`ReILConfig.ask_cut`): the step
    before an asked take-over keeps `f_demo_next = 0`, so the critic sees no cut there (the
    engine's row does the same), while who drives next is unchanged."""
    f = np.float32
    f_demo_next = learner_f_demo_next(step.f_demo_next, int(step.asked), ask_cut)
    return Batch(
        obs=np.asarray(step.obs, f).reshape(-1), action=np.asarray(step.action, f).reshape(-1),
        r_task=f(step.r_task), next_obs=np.asarray(step.next_obs, f).reshape(-1),
        terminated=f(step.terminated), f_demo=f(step.f_demo), f_demo_next=f(f_demo_next),
    )


@functools.partial(jax.jit, static_argnums=0)
def asks_at(learner: Learner, state: LearnerState, obs):
    """reil-ask's predictor at one observation: the critic predicts a take-over within
    `ask_within` steps (the engine's `seed_step` asks the same of the same state)."""
    c = learner.config
    return takeover_near(learner.value(state, obs[None])[0], c.gamma, c.ask_within, c.r_task_min)


class LearnerPolicy:
    """The acting policy backed by the learner's current actor parameters."""

    def __init__(self, owner: "OnlineLearner"):
        self.owner = owner

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        return np.asarray(self.owner.learner.act(self.owner.state.actor, jnp.asarray(obs, jnp.float32)))


def check_loop_config(c) -> None:
    """The Python loop runs the learner's switches and reil-ask's asking, not the CartPole
    protocol's (`ENGINE_FIELDS`: the authors' time limit and success rule), which only the
    CartPole engine runs."""
    from reil.algorithms.config import ENGINE_FIELDS, ReILConfig

    changed = [f"{f}={getattr(c, f)!r}" for f in ENGINE_FIELDS if getattr(c, f) != getattr(ReILConfig(), f)]
    if changed:
        raise ValueError(f"{', '.join(changed)}: the CartPole protocol's switches, run by `reil train cartpole` and "
                         "`reil bench cartpole` only")


class OnlineLearner:
    def __init__(self, learner: Learner, seed: int, state: LearnerState | None = None,
                 buffer: ReplayBuffer | None = None, env_steps: int = 0):
        self.learner = learner
        self.seed = seed
        c = learner.config
        check_loop_config(c)
        self.state = state if state is not None else learner.init(learner_key(seed))
        self.buffer = buffer if buffer is not None else buffer_init(c.buffer_capacity, learner.obs_dim, learner.act_dim)
        self.env_steps = env_steps
        self.metrics: dict = {}
        self._finite = True
        self.policy = LearnerPolicy(self)
        self.asking = Asking(self.asks, c.ask_steps) if c.ask_within else None
        """What `run_episode(asking=...)` takes: None unless the config asks (reil-ask)."""

    def asks(self, obs) -> bool:
        """Whether the agent asks for a take-over in `obs`: the critic of the current state (the
        updates after this step have not run yet) predicts one within `ask_within` steps."""
        return bool(asks_at(self.learner, self.state, jnp.asarray(obs, jnp.float32).reshape(-1)))

    def observe(self, step: Step, n_updates: int | None = None) -> None:
        """Store a final step and run the online updates that follow it (U/S by default)."""
        n = self.learner.config.updates_per_step if n_updates is None else n_updates
        self.state, self.buffer, self.metrics, finite = add_and_train(
            self.learner, self.state, self.buffer, step_to_row(step, self.learner.config.ask_cut),
            train_key(self.seed, self.env_steps), n)
        self.env_steps += 1
        # This sync costs nothing extra: the next action needs these updates finished anyway.
        # Checking here stops a diverged learner before its NaN actions reach the environment.
        if not bool(finite):
            self._finite = False
            raise TrainingDiverged(f"a loss became NaN/inf after environment step {self.env_steps - 1}")

    def pretrain(self, n_updates: int) -> dict:
        key = pretrain_key(self.seed)
        self.state, m = self.learner.pretrain_bc(self.state, self.buffer, key, n_updates)
        self._finite = self._finite & jnp.all(jnp.stack([jnp.isfinite(v) for v in m.values()]))
        return m

    def all_finite(self) -> bool:
        """True while no loss so far was NaN or infinite."""
        return bool(self._finite)

    def scalar_metrics(self) -> dict:
        return {k: float(v) for k, v in self.metrics.items()}
