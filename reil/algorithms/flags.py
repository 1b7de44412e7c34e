"""The flags, rewards and critic targets of ReIL (SPEC 2, paper Eqs. 4-6) - their only home.

Every learner (the MLP learner, the sequence learner, the vectorised benchmark) calls these
functions; nothing else in the project computes `Omega_int`, the reward or the TD target.
They work on NumPy and JAX arrays alike (pure element-wise arithmetic), so the hand-built
episodes of the tests and the jitted updates go through the same lines.

Data convention: a transition `t` carries `f_demo` (who produced `a_t`) and `f_demo_next`
(who produces `a_{t+1}`). At an episode end `f_demo_next = f_demo` (no take-over can follow).
"""
from __future__ import annotations

from typing import NamedTuple


class Flags(NamedTuple):
    omega_int: object  # last agent step before a take-over
    omega_task: object  # the step that ends the task (terminal, not a time-limit truncation)
    omega_mix: object  # where the critic stops bootstrapping


def learner_f_demo_next(f_demo_next, asked, ask_cut: bool):
    """The `f_demo_next` a learner's row stores (reil-ask, `ReILConfig.ask_cut`): with
    `ask_cut=False` the step before an asked take-over reads as the agent's going on (0), so the
    critic does not cut there, while who drives next is unchanged. `asked` is 0/1 (or bool)."""
    return f_demo_next if ask_cut else f_demo_next * (1 - asked)


def compute_flags(f_demo, f_demo_next, terminated, *, use_omega_int: bool = True) -> Flags:
    """`Omega_int_t = max(f_demo_{t+1} - f_demo_t, 0)`, `Omega_mix = max(Omega_int, Omega_task)`.

    A supervisor -> agent hand-back gives `f_demo_next - f_demo = -1`, clipped to 0: it keeps
    bootstrapping. IARL (`use_omega_int=False`) never cuts at a take-over.
    """
    diff = f_demo_next - f_demo
    omega_int = diff * (diff > 0) if use_omega_int else diff * 0
    omega_task = terminated * 1.0
    omega_mix = omega_int + omega_task - omega_int * omega_task  # max of two {0,1} flags
    return Flags(omega_int, omega_task, omega_mix)


def reil_reward(r_task, flags: Flags, r_int: float):
    """`R = (1 - Omega_int) R_task + Omega_int r_int` (paper Eq. 5)."""
    return (1.0 - flags.omega_int) * r_task + flags.omega_int * r_int


def iarl_reward(f_demo):
    """IARL's cartpole reward `R = 1 - f_demo`: a penalty while the supervisor drives."""
    return 1.0 - f_demo


def reward(r_task, f_demo, flags: Flags, *, kind: str, r_int: float):
    """The reward a variant trains its critic on; `kind` is the config's `reward` field."""
    if kind == "reil":
        return reil_reward(r_task, flags, r_int)
    if kind == "iarl":
        return iarl_reward(f_demo)
    raise ValueError(f"unknown reward kind {kind!r} (expected 'reil' or 'iarl')")


def critic_target(rew, flags: Flags, gamma: float, next_q):
    """`y_t = R_t + gamma (1 - Omega_mix_t) min_i Q'_i(s_{t+1}, pi'(s_{t+1}) + noise)`.

    `next_q` is the already-minimised twin target value at `s_{t+1}`.
    """
    return rew + gamma * (1.0 - flags.omega_mix) * next_q


def broadcast_critic_target(rew, flags: Flags, gamma: float, next_q):
    """The authors' target (iil-cartpole trainer.py:80-81, 95, 101; `critic_target_form='broadcast'`):
    `R` and `Omega_mix` of shape (B,) broadcast against the (B, 1) critic output into the BxB
    `y_ij = R_j + gamma (1 - Omega_mix_j) Q'_i`. In the mean-squared loss row i's B targets act
    as their mean (the same gradient), which is this (B,) target: no row's own cut or reward
    counts, only the minibatch's mean of them."""
    return rew.mean() + gamma * (1.0 - flags.omega_mix.mean()) * next_q


def check_r_int(r_int: float, r_task_min: float, gamma: float) -> None:
    """Reject configurations that break `r_int < min(R_task) / (1 - gamma)` (paper Eq. 6).

    With the constraint broken, an action that provokes a take-over could be worth more than
    never being corrected, and the agent would learn to "cheat".
    """
    bound = r_task_min / (1.0 - gamma)
    if not r_int < bound:
        raise ValueError(
            f"r_int={r_int} violates r_int < min(R_task)/(1-gamma) = {r_task_min}/(1-{gamma}) = {bound:g}"
        )


def bc_weight(f_demo, beta: float):
    """Behaviour-cloning weight `f_demo + beta (1 - f_demo)`: 1 on supervisor rows, beta on agent rows."""
    return f_demo + beta * (1.0 - f_demo)
