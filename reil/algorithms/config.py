"""Learner configuration: one frozen dataclass, every SPEC 2 variant a named preset.

The paper's hyper-parameters live here and nowhere else: `PAPER_HPARAMS[env_family]` holds the
tables "Simulated Cartpole Algorithm Parameters" and "Mobile Robot Navigation Algorithm
Parameters"; `VARIANTS` says what each named algorithm changes. `make_config(algo, env)` joins
the two; the result is hashable (a static argument of `jax.jit`) and round-trips through JSON.
Tasks outside the paper use the `general` family (`GENERAL_HPARAMS`, `general_config`), whose
`r_int` and `alpha` are derived from the declared bounds of the task reward.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Literal, get_args

from reil.algorithms.fields import coerce_fields, field_types
from reil.algorithms.flags import check_r_int
from reil.errors import ALGO_KEY

Activation = Literal["silu", "relu", "tanh", "elu"]
NoiseForm = Literal["additive", "mixture"]
ACTIVATIONS = get_args(Activation)
NOISE_FORMS = get_args(NoiseForm)


@dataclass(frozen=True)
class ReILConfig:
    """Everything the learner needs. Field names follow the paper's symbols."""

    algo: str = "reil"
    """Variant name (SPEC 2 table); informational once the switches below are resolved."""
    # --- what the variant uses -------------------------------------------------------
    critic: bool = True
    """Train twin critics and put `alpha * Q` in the actor objective (False: pure BC)."""
    bc: bool = True
    """Behaviour-cloning term `(f_demo + beta (1 - f_demo)) ||pi(s) - a||^2` in the actor loss."""
    reward: Literal["reil", "iarl"] = "reil"
    """'reil': `(1-Omega_int) R_task + Omega_int r_int`; 'iarl': `1 - f_demo`."""
    use_omega_int: bool = True
    """Stop bootstrapping at the last agent step before a take-over (False for IARL)."""
    sample_from: Literal["all", "supervisor"] = "all"
    """'all' rows of the replay memory, or 'supervisor' rows only (HG-DAgger's data set)."""
    pretrain_demo_steps: int = 0
    """Whole-task supervisor demonstration steps collected before IIL begins (`-pretrained`)."""
    pretrain_updates: int = 0
    """BC updates on those demonstrations before IIL begins."""
    # --- paper hyper-parameters ------------------------------------------------------
    actor_lr: float = 1e-6
    """Actor Adam learning rate, in (0, 1)."""
    actor_weight_decay: float = 1e-4
    """Actor L2 weight decay (added to the gradient, as PyTorch Adam's), >= 0."""
    critic_lr: float = 1e-4
    """Critic Adam learning rate, in (0, 1)."""
    gamma: float = 0.99
    """Discount factor, in (0, 1)."""
    tau: float = 0.005
    """Polyak rate of the target networks, in (0, 1]."""
    target_noise: float = 0.2
    """TD3 target-policy smoothing noise scale (its form: `target_noise_form`), >= 0."""
    target_noise_clip: float = 0.5
    """TD3 clip of the target-policy noise, >= 0."""
    policy_delay: int = 2
    """Actor and target networks move once every `policy_delay` critic updates (TD3's U/P)."""
    alpha: float = 0.05
    """Weight of `Q(s, pi(s))` in the actor objective, >= 0."""
    beta: float = 0.1
    """BC weight of agent-driven rows (supervisor rows weigh 1), in [0, 1]."""
    batch_size: int = 24
    """Rows per minibatch, >= 1."""
    updates_per_step: int = 50
    """U/S: learner updates after each environment step (online, CartPole)."""
    epochs_per_episode: int = 0
    """Updates between episodes, in passes over the memory (navigation); 0 = off."""
    r_int: float = 1.0
    """Reward of the step before a take-over; must satisfy `r_int < min(R_task)/(1-gamma)`."""
    r_task_min: float = 1.0
    """`min(R_task)` of the environment, for the constraint `r_int < min(R_task)/(1-gamma)`."""
    # --- networks and data -----------------------------------------------------------
    hidden: tuple[int, ...] = (100, 100)
    """Hidden layer widths of the actor and of each critic, e.g. [64,64]."""
    activation: Activation = "silu"
    """Hidden-layer activation."""
    squash: Literal["tanh", "clip"] = "tanh"
    """'tanh' squashes the actor output to the action bounds; 'clip' clips a linear output."""
    exploration_noise: float = 0.2
    """Exploration noise scale on agent and supervisor actions alike (reference runs); its form
    is `exploration_noise_form`."""
    buffer_capacity: int = 60_000
    """Rows of the replay memory (a ring), >= batch_size; bounded by `reil.data.buffer.MEMORY_LIMIT_BYTES`."""
    # --- the authors' experiment code where it reads the paper otherwise (diagnostics) ----
    # SPEC 3 / TD3 by default. `AUTHORS_CODE` below sets all seven as `ruke1ire/iil-cartpole`
    # (the paper's CartPole code: `model.py`, `trainer.py`, `algorithms.py`) has them.
    exploration_noise_form: NoiseForm = "additive"
    """'additive': `clip(a + noise * N(0, 1) * half range)`; 'mixture': `(1 - noise) a + noise *
    U(low, high)`, one draw per step (the authors' `NNActor.forward(noise=...)`, model.py:22-23,
    called with noise 0.2 by algorithms.py:41, 44)."""
    target_noise_form: Literal["td3", "mixture"] = "td3"
    """'td3': `clip(pi'(s') + clip(target_noise * N(0, 1), +-target_noise_clip))`, a draw per row;
    'mixture': `(1 - target_noise) pi'(s') + target_noise * U(low, high)`, one draw per minibatch
    (the authors' `torch.rand(1)` in the target actor's forward, model.py:22 via trainer.py:85)."""
    twin_critic_init: Literal["independent", "copy"] = "independent"
    """'independent' draws: TD3's twins; 'copy': the second critic starts as a copy of the first,
    as the authors' `pickle` copy does (trainer.py:56, 59). Trained on the same rows and targets the two then stay
    equal, so `min(Q1', Q2')` is one critic."""
    actor_every_update: bool = False
    """False: the actor (BC and `alpha Q`) and the targets move every `policy_delay`-th update
    (SPEC 2, TD3). True: a BC step after every critic update, `alpha Q` joining it every
    `policy_delay`-th, and the targets Polyak-averaged after every update (the authors' code,
    trainer.py:119-161)."""
    critic_target_form: Literal["per_row", "broadcast"] = "per_row"
    """'per_row': each row regresses on its own `y_t` (SPEC 2). 'broadcast': the authors' target,
    whose (B,) rewards and cut flags broadcast against the (B, 1) critic output into a BxB matrix
    (trainer.py:80-81, 95, 101): row i regresses on `mean_j R_j + gamma (1 - mean_j Omega_mix_j)
    Q'(s'_i)`, so no row's bootstrap is cut at its own take-over or fall."""
    supervisor_rows: Literal["drawn", "masked"] = "drawn"
    """With `sample_from='supervisor'` (HG-DAgger): 'drawn': every minibatch is `batch_size`
    supervisor rows; 'masked': `batch_size` rows of the whole memory, the BC loss averaged over the
    supervisor rows among them and no update when there are none (the authors' `SL` trainer,
    trainer.py:190-216)."""
    time_limit: Literal["truncate", "terminal"] = "truncate"
    """CartPole's 3000-step limit. 'truncate': the bootstrap goes on (Gymnasium's TimeLimit);
    'terminal': the last step is terminal with task reward `1 - 0.95` (the authors' env.py:4,
    18-32; that env defaults its own gamma to 0.95). Run by the CartPole engine only."""
    success_rule: Literal["consecutive", "mean_segment"] = "consecutive"
    """'consecutive': `success_len` agent steps in a row in one episode (SPEC 3). 'mean_segment':
    an episode whose agent steps per agent segment, `agent steps / (take-overs + 1)` (the authors'
    `avg_agn`, algorithms.py:54-57, 78), reach 29/30 of `success_len` (their `avg_agn >= 2900` of
    3000-step episodes, train_agent_SLRL.py:75). Run by the CartPole engine only."""

    # --- reil-ask: the critic proposes a take-over (reil.algorithms.takeover) ------------
    ask_within: int = 0
    """The agent asks the supervisor to take over when the critic predicts a take-over within
    this many steps (`steps_to_takeover <= ask_within`); 0: it never asks (the paper's ReIL)."""
    ask_steps: int = 10
    """An asked take-over lasts this many supervisor steps; then the supervisor's own rule
    applies again (hand back inside `D_good`). >= 1."""
    ask_cut: bool = True
    """True: the step before an asked take-over is cut and gets `r_int`, as before any take-over
    (the paper's `Omega_int`). False: it bootstraps on (an asked take-over is no mistake), so the
    critic does not learn that a take-over follows where the agent asked."""

    def __post_init__(self):
        # every value as its field's type (`reil.algorithms.fields`): "false" is False, 2.5 no int
        for name, value in coerce_fields(type(self), {n: getattr(self, n) for n in field_types(type(self))}).items():
            object.__setattr__(self, name, value)
        validate(self)

    def replace(self, **changes) -> "ReILConfig":
        coerce_fields(type(self), changes)  # unknown names: one line listing the valid ones
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ReILConfig":
        return cls(**coerce_fields(cls, d))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def validate(c: ReILConfig) -> None:
    """Out-of-range hyper-parameters raise ValueError with the offending field named. Types and
    the choices of the `Literal` fields are checked before, by `__post_init__` (`reil.algorithms.fields`)."""
    _check(c.critic or c.bc, "a learner needs a critic, a BC term, or both")
    for name in ("actor_lr", "critic_lr"):
        v = getattr(c, name)
        _check(0.0 < v < 1.0, f"{name} must be in (0, 1), got {v}")
    _check(c.actor_weight_decay >= 0.0, f"actor_weight_decay must be >= 0, got {c.actor_weight_decay}")
    _check(0.0 < c.gamma < 1.0, f"gamma must be in (0, 1), got {c.gamma}")
    _check(0.0 < c.tau <= 1.0, f"tau must be in (0, 1], got {c.tau}")
    _check(c.target_noise >= 0.0 and c.target_noise_clip >= 0.0, "target_noise and target_noise_clip must be >= 0")
    _check(c.policy_delay >= 1, f"policy_delay must be >= 1, got {c.policy_delay}")
    _check(c.alpha >= 0.0, f"alpha must be >= 0, got {c.alpha}")
    _check(0.0 <= c.beta <= 1.0, f"beta must be in [0, 1], got {c.beta}")
    _check(c.batch_size >= 1, f"batch_size must be >= 1, got {c.batch_size}")
    _check(c.updates_per_step >= 0, f"updates_per_step must be >= 0, got {c.updates_per_step}")
    _check(c.epochs_per_episode >= 0, f"epochs_per_episode must be >= 0, got {c.epochs_per_episode}")
    _check(c.exploration_noise >= 0.0, f"exploration_noise must be >= 0, got {c.exploration_noise}")
    # A mixture weight is a convex weight; each noise is checked only when it is itself a mixture
    # (a TD3 target noise of 1.5 beside mixture exploration is a legal setting).
    if c.exploration_noise_form == "mixture":
        _check(c.exploration_noise <= 1.0,
               f"exploration_noise is a 'mixture' weight and must be in [0, 1], got {c.exploration_noise}")
    if c.target_noise_form == "mixture":
        _check(c.target_noise <= 1.0, f"target_noise is a 'mixture' weight and must be in [0, 1], got {c.target_noise}")
    _check(len(c.hidden) >= 1 and all(h >= 1 for h in c.hidden), f"hidden sizes must be >= 1, got {c.hidden}")
    _check(c.buffer_capacity >= c.batch_size, f"buffer_capacity must be >= batch_size, got {c.buffer_capacity}")
    _check(c.pretrain_demo_steps >= 0 and c.pretrain_updates >= 0, "pretrain sizes must be >= 0")
    _check(c.ask_within >= 0, f"ask_within must be >= 0, got {c.ask_within}")
    _check(c.ask_steps >= 1, f"ask_steps must be >= 1, got {c.ask_steps}")
    if c.ask_within:
        _check(c.critic, "ask_within needs a critic: the take-over predictor is the critic's")
        # the predictor reads Q as discounted steps worth at least r_task_min each (reil.algorithms.takeover)
        _check(c.r_task_min > 0, f"ask_within needs a positive per-step task reward (r_task_min > 0, got "
               f"{c.r_task_min}): the take-over predictor reads the critic's value as discounted steps")
    if c.critic and c.reward == "reil":
        check_r_int(c.r_int, c.r_task_min, c.gamma)


# The authors' CartPole experiment code (github.com/ruke1ire/iil-cartpole at d687a53) where it
# reads the paper otherwise than SPEC 2/3 and TD3 do, all seven places: `--profile authors`.
AUTHORS_CODE: dict = dict(exploration_noise_form="mixture", target_noise_form="mixture",
                          twin_critic_init="copy", actor_every_update=True, critic_target_form="broadcast",
                          supervisor_rows="masked", time_limit="terminal", success_rule="mean_segment")
# Fields of the CartPole protocol rather than of the learner: the authors' time limit and success
# rule. The CartPole engine runs them; the Python loop refuses them (reil-ask's asking runs in both).
ENGINE_FIELDS = ("time_limit", "success_rule")

# `--profile NAME` of `reil train` and `reil bench cartpole`: config fields set before `--config`
# and `--set` (which win). 'paper': SPEC 2/3 and TD3 as the paper writes them (the defaults);
# 'authors': every place where the authors' CartPole code reads the paper otherwise.
PROFILES: dict[str, dict] = {"paper": {}, "authors": AUTHORS_CODE}
DEFAULT_PROFILE = "paper"

# The paper's two hyper-parameter tables. `r_int`/`r_task_min` come from the environments'
# reward definitions (SPEC 3: R_task = r_int = 1; SPEC 4: R_task >= 1, r_int = 0).
PAPER_HPARAMS: dict[str, dict] = {
    "cartpole": dict(
        batch_size=24, updates_per_step=50, actor_lr=1e-6, actor_weight_decay=1e-4, critic_lr=1e-4,
        gamma=0.99, tau=0.005, target_noise=0.2, policy_delay=2, alpha=0.05, beta=0.1,
        r_int=1.0, r_task_min=1.0, exploration_noise=0.2, hidden=(100, 100),
    ),
    "nav": dict(
        batch_size=32, updates_per_step=0, epochs_per_episode=10, actor_lr=2e-4, actor_weight_decay=1e-3,
        critic_lr=5e-4, gamma=0.95, tau=0.005, target_noise=0.2, policy_delay=2, alpha=0.2, beta=0.1,
        r_int=0.0, r_task_min=1.0, exploration_noise=0.0,
    ),
}

# What each SPEC 2 variant changes relative to full ReIL.
_PRETRAIN = dict(pretrain_demo_steps=3000, pretrain_updates=2000)
VARIANTS: dict[str, dict] = {
    "reil": {},
    "reil-only-rl": dict(bc=False),
    "reil-only-bc": dict(critic=False),
    "reil-pretrained": dict(_PRETRAIN),
    "hg-dagger": dict(critic=False, beta=0.0, sample_from="supervisor"),
    "hg-dagger-pretrained": dict(critic=False, beta=0.0, sample_from="supervisor", **_PRETRAIN),
    "iarl": dict(reward="iarl", use_omega_int=False, beta=0.0),
    # beyond the paper: the critic proposes a take-over before the mistake (`ask_within`).
    # Chosen on seeds 100-104 (never the table's 0-19; docs/results/cartpole-ask): asking within
    # 10 steps for one supervisor step, without the cut, gave 499.2 supervised steps, 28.0 forced
    # take-overs and 13.0 falls against ReIL's 612.4, 47.2 and 22.8; with the cut (the paper's
    # Omega_int at asked take-overs too) asking fed on itself: 0 of 5 successes
    "reil-ask": dict(ask_within=10, ask_steps=1, ask_cut=False),
}
ALGORITHMS = tuple(VARIANTS)
ENV_FAMILIES = tuple(PAPER_HPARAMS)

# Tasks outside the paper (`reil.ReIL` on any Gymnasium env, `reil.register_task`). TD3's
# learning rates, target noise, tau and delay (Fujimoto et al. 2018; TD3+BC keeps them), because
# the paper's CartPole table is tuned to one 4-D task at 50 updates per step: its actor_lr of 1e-6
# barely moves a new task's actor within thousands of steps, and its nav table updates only
# between episodes. Not TD3's one update per step on batches of 256 with 256-256 networks: a
# supervisor's corrections are few and costly, so each is reused by 4 updates per step, on batches
# of 64 with the paper's 100-100 networks, which keeps those updates cheap on a CPU (Pendulum-v1,
# 3,000 steps, 2026-12-18: supervised steps per episode from 141 to 85, first vs last 3 episodes,
# in 17 s; 256-256, batch 256, 2 updates: 138 to 122 in 62 s, the shared machine busier). No
# weight decay (TD3 has none); exploration noise 0.1 of the half range (TD3's 0.1 max_action).
# A replay memory of 100k rows, not 1M: the whole memory is checkpointed after every episode.
# `r_int` and `alpha` are derived from the reward bounds by `general_config`.
GENERAL_HPARAMS: dict = dict(
    batch_size=64, updates_per_step=4, actor_lr=3e-4, actor_weight_decay=0.0, critic_lr=3e-4,
    gamma=0.99, tau=0.005, target_noise=0.2, target_noise_clip=0.5, policy_delay=2, beta=0.1,
    exploration_noise=0.1, hidden=(100, 100), activation="relu", buffer_capacity=100_000,
)
GENERAL_FAMILY = "general"
FAMILIES = (*ENV_FAMILIES, GENERAL_FAMILY)
TD3_BC_ALPHA = 2.5  # TD3+BC's weight of the normalised Q term (Fujimoto & Gu 2021)


def typed_overrides(overrides: dict) -> dict:
    """Field overrides (`--set` text, a `--config` file's values, Python values) as their fields'
    types; the algorithm is not one of them (`make_config`'s first argument, `--algo`)."""
    if "algo" in overrides:
        raise ValueError(ALGO_KEY)
    return coerce_fields(ReILConfig, overrides, exclude=("algo",))


def derive_r_int(r_task_min: float, gamma: float) -> float:
    """An `r_int` that satisfies `r_int < min(R_task)/(1-gamma)` (paper Eq. 6) with a margin of
    10% of the bound (at least 1), and is never above the worst one-step reward: a take-over
    must cost more than any trajectory of the worst rewards the agent could collect instead."""
    bound = r_task_min / (1.0 - gamma)
    return float(min(r_task_min, bound - max(0.1 * abs(bound), 1.0)))


def derive_alpha(r_int: float, reward_bounds: tuple[float, float], gamma: float) -> float:
    """TD3+BC's `2.5 / mean|Q|`, computed once from the declared bounds of Q instead of per
    minibatch (the learner keeps the paper's fixed `alpha`): `|Q|` is at most the larger of
    `|r_int|` and `max|R_task| / (1-gamma)`. For CartPole's bounds (1, 1) this gives 0.025; the
    paper's table has 0.05. Assumes actions of order 1, as TD3+BC's normalised actions are."""
    scale = max(abs(r_int), max(abs(b) for b in reward_bounds) / (1.0 - gamma), 1e-6)
    return float(TD3_BC_ALPHA / scale)


def general_config(algo: str = "reil", *, reward_bounds: tuple[float, float] | None = None, **overrides) -> ReILConfig:
    """`algo` on a task outside the paper: `GENERAL_HPARAMS`, `r_int` from `derive_r_int` and
    `alpha` from `derive_alpha`, then `overrides` (any field; an explicit `r_int` is still checked
    against Eq. 6). `reward_bounds=(low, high)` bounds one step's task reward; `r_task_min=low`
    alone also works (then `alpha` uses `low` only)."""
    if algo not in VARIANTS:
        raise ValueError(f"unknown algorithm {algo!r}; choose from {', '.join(ALGORITHMS)}")
    overrides = typed_overrides(overrides)
    if reward_bounds is not None:
        try:
            low, high = (float(b) for b in reward_bounds)
        except (TypeError, ValueError):
            raise ValueError(f"reward_bounds must be (low, high) of one step's reward, got {reward_bounds!r}") from None
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ValueError(f"reward_bounds must be finite with low <= high, got {reward_bounds!r}")
        if "r_task_min" in overrides and float(overrides["r_task_min"]) != low:
            raise ValueError(f"r_task_min={overrides['r_task_min']} contradicts reward_bounds low={low}")
        bounds = (low, high)
    elif "r_task_min" in overrides:
        low = float(overrides["r_task_min"])
        bounds = (low, low)
    else:
        needs_r_int = VARIANTS[algo].get("critic", True) and VARIANTS[algo].get("reward", "reil") == "reil"
        if needs_r_int:
            raise ValueError("cannot derive r_int: declare the bounds of one step's task reward, "
                             "reward_bounds=(low, high) (or r_task_min=low), so that r_int < low/(1-gamma) holds")
        bounds = (0.0, 1.0)  # IARL's reward is 1 - f_demo; BC-only variants have no critic
        low = 0.0
    gamma = float(overrides.get("gamma", GENERAL_HPARAMS["gamma"]))
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got {gamma}")
    r_int = float(overrides.get("r_int", derive_r_int(low, gamma)))
    derived = dict(r_task_min=low, r_int=r_int, alpha=derive_alpha(r_int, bounds, gamma))
    return ReILConfig(algo=algo, **{**GENERAL_HPARAMS, **derived, **VARIANTS[algo], **overrides})


def make_config(algo: str, env_family: str = "cartpole", **overrides) -> ReILConfig:
    """The paper's configuration of `algo` on `env_family`, with optional field overrides;
    `env_family="general"` is `general_config(algo, **overrides)` (which also takes
    `reward_bounds`)."""
    if algo not in VARIANTS:
        raise ValueError(f"unknown algorithm {algo!r}; choose from {', '.join(ALGORITHMS)}")
    if env_family == GENERAL_FAMILY:
        return general_config(algo, **overrides)
    if env_family not in PAPER_HPARAMS:
        raise ValueError(f"unknown environment family {env_family!r}; choose from {', '.join(FAMILIES)}")
    overrides = typed_overrides(overrides)
    return ReILConfig(algo=algo, **{**PAPER_HPARAMS[env_family], **VARIANTS[algo], **overrides})


__all__ = ["ReILConfig", "make_config", "general_config", "typed_overrides", "ACTIVATIONS", "NOISE_FORMS", "derive_r_int", "derive_alpha", "ALGORITHMS", "AUTHORS_CODE",
           "ENV_FAMILIES", "FAMILIES", "GENERAL_HPARAMS", "PAPER_HPARAMS", "VARIANTS"]
