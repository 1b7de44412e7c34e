"""The interaction loop: the agent drives, the supervisor watches and takes over.

One implementation for simulated experts, people at a keyboard or gamepad, and real robots
(anything that implements `reil.supervisors.base.Supervisor` and a Gymnasium-like env). Every
step is recorded with the fields of SPEC 1, and handed to `on_step` as soon as it is final -
that is where an online learner stores it and runs its updates.

A step becomes final once the controller of the *next* step is known (`f_demo_next`, from
which the flags are computed): the supervisor's decision for `s_{t+1}` is asked right after
`env.step`, exactly once, and reused as `f_demo` of step `t+1`.

reil-ask (`Asking`, from `OnlineLearner.asking`): right after that decision, the agent, driving,
asks for a take-over where the supervisor would not take over and the critic predicts one near;
the supervisor then drives `ask_steps` steps (`Supervisor.drive_asked`) before its own rule
applies again - the CartPole engine's `env_transition`, whose semantics this is. `Step.asked`
marks the step after which an asked take-over starts; `Step.f_demo_next` stays who drives next
(the learner's row may hide the cut: `reil.interaction.online.step_to_row`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Protocol

import numpy as np

from reil.supervisors.base import Supervisor


class Agent(Protocol):
    """The acting policy (what the loop, the teleop window and a robot call)."""

    def reset(self) -> None: ...

    def act(self, obs) -> np.ndarray: ...


class ZeroAgent:
    """An agent that proposes the zero action (recording pure demonstrations, tests)."""

    def __init__(self, act_dim: int):
        self.act_dim = act_dim

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        return np.zeros(self.act_dim, np.float32)


@dataclass
class Step:
    obs: Any
    action: np.ndarray  # executed (after the swap and the exploration noise)
    agent_action: np.ndarray  # what the agent proposed, on every step
    label: Optional[np.ndarray]  # the supervisor's desired action (None where unknown)
    f_demo: int
    f_demo_next: int
    r_task: float
    terminated: bool
    truncated: bool
    next_obs: Any
    f_s: bool
    info: dict = field(default_factory=dict)
    asked: bool = False  # the agent asked for the take-over that starts on the next step (reil-ask)


@dataclass(frozen=True)
class Asking:
    """reil-ask in the loop: `asks(obs)`, whether the agent would ask for a take-over in `obs`
    (the critic predicts one within `ask_within` steps), and `steps`, how many steps an asked
    take-over lasts (`ask_steps`)."""

    asks: Callable[[Any], bool]
    steps: int


@dataclass
class Episode:
    steps: list[Step]
    wall_time_s: float
    cut: bool = False  # stopped by the caller's step budget, not by the environment

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def f_demo(self) -> np.ndarray:
        return np.array([s.f_demo for s in self.steps], np.int8)

    @property
    def supervised_steps(self) -> int:
        return int(self.f_demo.sum())

    @property
    def asked_takeovers(self) -> int:
        return sum(s.asked for s in self.steps)

    @property
    def agent_segments(self) -> list[int]:
        from reil.metrics.episode import agent_segment_lengths

        return agent_segment_lengths(self.f_demo)


def _as_action(a, low, high) -> np.ndarray:
    return np.clip(np.asarray(a, np.float32).reshape(np.shape(low)), low, high).astype(np.float32)


def exploration_gain(form: str, std: float) -> np.float32:
    """The factor on the acting policy's action: 1 for 'additive' noise, `1 - std` for the
    authors' 'mixture' (`ReILConfig.exploration_noise_form`)."""
    return np.float32(1.0) if form == "additive" else np.float32(1.0 - std)


def exploration_offset(form: str, std: float, low, high, z):
    """What the noise adds to `gain * action` (float64), from standard-normal draws `z`:
    'additive', `std * N(0, 1)` scaled to half the action range; 'mixture', `std * U(low, high)`
    with the uniform made from `z` by the normal CDF. `reil.bench.vector` uses this too."""
    low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
    if form == "additive":
        return std * ((high - low) / 2.0) * z
    from scipy.special import ndtr  # not at the top: the default (additive) path, every step of the loop, needs no scipy

    return std * (low + ndtr(z) * (high - low))


def run_episode(
    env,
    agent: Agent,
    supervisor: Supervisor,
    *,
    seed: int | None = None,
    noise: Optional[np.random.Generator] = None,
    noise_std: float = 0.0,
    noise_form: str = "additive",
    max_steps: int | None = None,
    on_step: Callable[[Step], None] | None = None,
    keep_info: bool = False,
    reset_options: dict | None = None,
    asking: Asking | None = None,
) -> Episode:
    """Run one episode; returns its record.

    Exploration noise is applied to the executed action whoever produced it (the reference runs
    did so for agent and supervisor): `noise_std * N(0, 1)` scaled to half the action range is
    added to it ('additive'), or it is mixed with a uniform action ('mixture', the authors' code;
    `exploration_gain`, `exploration_offset`). `asking`: reil-ask (`Asking`, the module's docstring).
    """
    low = np.asarray(env.action_space.low, np.float32)
    high = np.asarray(env.action_space.high, np.float32)
    gain = exploration_gain(noise_form, noise_std)
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed, options=reset_options)
    agent.reset()
    supervisor.reset(obs, info)
    f_demo = int(supervisor.wants_control(obs, info))
    steps: list[Step] = []
    cut = False
    asked_left = 0  # supervisor steps still owed to an asked take-over
    while max_steps is None or len(steps) < max_steps:
        agent_action = _as_action(agent.act(obs), low, high)
        if f_demo:
            label = _as_action(supervisor.act(obs, info), low, high)
            action = label
        else:
            raw_label = supervisor.label(obs, info)
            label = None if raw_label is None else _as_action(raw_label, low, high)
            action = agent_action
        if noise is not None and noise_std > 0.0:
            offset = exploration_offset(noise_form, noise_std, low, high, noise.standard_normal(action.shape))
            action = np.clip(gain * action + offset, low, high).astype(np.float32)
        next_obs, r_task, terminated, truncated, next_info = env.step(action)
        done = bool(terminated or truncated)
        last = done or (max_steps is not None and len(steps) + 1 >= max_steps)
        # no take-over can follow the last step of an episode (or of the caller's budget)
        f_demo_next, asked = f_demo, False
        if not last:
            f_demo_next = int(supervisor.wants_control(next_obs, next_info))
            if asking is not None:
                f_demo_next, asked, asked_left = _ask(asking, supervisor, next_obs, next_info, f_demo,
                                                      f_demo_next, asked_left)
        step = Step(
            obs=obs, action=action, agent_action=agent_action, label=label, f_demo=f_demo,
            f_demo_next=f_demo_next, r_task=float(r_task), terminated=bool(terminated), truncated=bool(truncated),
            next_obs=next_obs, f_s=bool(supervisor.task_done(next_obs, next_info)),
            info=dict(next_info) if keep_info else {}, asked=asked,
        )
        steps.append(step)
        if on_step is not None:
            on_step(step)
        if last:
            cut = not done
            break
        obs, info, f_demo = next_obs, next_info, f_demo_next
    return Episode(steps=steps, wall_time_s=time.perf_counter() - t0, cut=cut)


def _ask(asking: Asking, supervisor: Supervisor, obs, info, f_demo: int, rule: int, left: int) -> tuple[int, bool, int]:
    """reil-ask after the supervisor's rule decided `rule` for the next step's `obs`: the agent,
    driving, asks where the rule would not take over and `asking.asks(obs)`; the supervisor then
    drives `asking.steps` steps from `obs` on, whatever its rule says (a supervisor that cannot be
    made to drive, a person, ends the asked take-over). `left`: the asked steps still owed before
    this one. Returns `(f_demo_next, asked, left after it)` (`env_transition`'s `asked_left`)."""
    owed = left > 0
    asked = not f_demo and not rule and bool(asking.asks(obs))
    if (owed or asked) and not rule and not supervisor.drive_asked(obs, info):
        return rule, False, 0
    left = asking.steps - 1 if asked else (left - 1 if owed else 0)
    return int(rule or owed or asked), asked, left
