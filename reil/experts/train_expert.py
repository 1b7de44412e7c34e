"""`reil expert train cartpole`: the simulated supervisor's expert, plain TD3 without interventions.

The expert is the same MLP actor, trained by the same learner with the `reil-only-rl` switches
(no BC term, nobody ever takes over, so `f_demo = 0` everywhere and the flags reduce to TD3's
terminal flag) and standard TD3 settings rather than the paper's IIL ones. Training stops once
the deterministic policy meets the targets of `train_cartpole_expert`: it balances 3000 steps
from reset, keeps up edge-of-D_good states and hands back carts parked at the edge.
"""
from __future__ import annotations

import functools
import json
import time
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

import reil  # noqa: F401
from reil.algorithms.config import NOISE_FORMS, make_config
from reil.envs.cartpole import MAX_EPISODE_STEPS
from reil.experts.recoverability import LQR_WEIGHTS, lqr_gain, rollout, steps_up
from reil.interaction.loop import exploration_gain, exploration_offset, run_episode
from reil.interaction.online import OnlineLearner
from reil.interaction.seeding import StepNoise, episode_seed
from reil.models.mlp import Actor
from reil.models.policy import actor_meta, save_policy
from reil.supervisors.cartpole import SPEC_D_GOOD
from reil.supervisors.base import NoSupervisor

EXPERT_TD3 = dict(actor_lr=1e-3, actor_weight_decay=0.0, critic_lr=1e-3, alpha=1.0, batch_size=128,
                  updates_per_step=1, exploration_noise=0.1, buffer_capacity=200_000)


# Half the training episodes start anywhere in (roughly) D_good, not only near upright: the
# expert must recover the states where it takes over, which upright starts never visit.
WIDE_RESET = {"low": [-2.0, -2.0, -0.2, -2.0], "high": [2.0, 2.0, 0.2, 2.0]}


def reset_states(n: int, seed: int) -> np.ndarray:
    """`n` reset states of `reil/ContinuousCartPole-v0`, trial i seeded by `episode_seed(seed, i)`."""
    env = gym.make("reil/ContinuousCartPole-v0")
    return np.stack([env.reset(seed=episode_seed(seed, i))[0] for i in range(n)])


@functools.partial(jax.jit, static_argnums=(0, 3))
def balance_lengths(act_fn, params, states, horizon: int = MAX_EPISODE_STEPS, noise=None, gain=1.0):
    """Steps each trial stays up under the policy (vectorised over trials). `noise`, if given,
    is (horizon, trials, act_dim): the action is `clip(gain * a + noise, -1, 1)`, as the
    protocol's exploration noise acts on the supervisor's actions; None: deterministic."""
    if noise is None:
        return steps_up(lambda s, t: act_fn(params, s), states, horizon)
    return steps_up(lambda s, z: jnp.clip(gain * act_fn(params, s) + z, -1.0, 1.0), states, horizon, noise)


def _noise(noise_std: float, seed: int, horizon: int, n_trials: int, form: str = "additive") -> dict:
    """`balance_lengths`' noise keywords for the protocol's exploration noise of scale `noise_std`
    in `form` (`ReILConfig.exploration_noise_form`, made by the loop's own functions); {} for none."""
    if not noise_std >= 0.0:  # NaN too
        raise ValueError(f"the noise std must be >= 0, got {noise_std}")
    if form not in NOISE_FORMS:
        raise ValueError(f"the noise form must be one of {NOISE_FORMS}, got {form!r}")
    if form == "mixture" and noise_std > 1.0:
        raise ValueError(f"a 'mixture' noise weight must be in [0, 1], got {noise_std}")
    if noise_std == 0.0:
        return {}
    z = np.asarray(jax.random.normal(jax.random.PRNGKey(seed), (horizon, n_trials, 1), jnp.float32))
    offset = exploration_offset(form, noise_std, [-1.0], [1.0], z)
    return dict(noise=jnp.asarray(offset, jnp.float32), gain=float(exploration_gain(form, noise_std)))


def balance_successes(act_fn, params, n_trials: int = 100, seed: int = 12345, noise_std: float = 0.0,
                      noise_form: str = "additive") -> int:
    lengths = balance_lengths(act_fn, params, jnp.asarray(reset_states(n_trials, seed)), MAX_EPISODE_STEPS,
                              **_noise(noise_std, seed, MAX_EPISODE_STEPS, n_trials, noise_form))
    return int(jnp.sum(lengths >= MAX_EPISODE_STEPS))


EDGE_TRIALS = 200  # edge-of-D_good states the expert is checked on (training target: 150 of them)


def recoveries(act_fn, params, n_trials: int = EDGE_TRIALS, seed: int = 54321, horizon: int = 500,
               noise_std: float = 0.0, noise_form: str = "additive") -> int:
    """Of `n_trials` states drawn on the edge of D_good (|x| 1.9-2.0 moving outwards, or the
    pole at 10-12 degrees), how many the policy keeps up for `horizon` steps."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-0.3, 0.3, (n_trials, 4))
    half = n_trials // 2
    sign = rng.choice([-1.0, 1.0], n_trials)
    s[:half, 0] = sign[:half] * rng.uniform(1.9, 2.0, half)
    s[:half, 1] = sign[:half] * rng.uniform(0.0, 1.0, half)
    s[half:, 2] = sign[half:] * rng.uniform(0.17, 0.21, n_trials - half)
    lengths = balance_lengths(act_fn, params, jnp.asarray(s, jnp.float32), horizon,
                              **_noise(noise_std, seed, horizon, n_trials, noise_form))
    return int(jnp.sum(lengths >= horizon))


PARKED_TRIALS, PARKED_WITHIN = 100, 50
# At least half, a round bar and not a tuned one: the first shipped expert (42) fell below it,
# which is what made its supervisor hold on to parked carts (docs/results/cartpole).
PARKED_TARGET = 50


def parked_handbacks(act_fn, params, n_trials: int = PARKED_TRIALS, seed: int = 2024, within: int = PARKED_WITHIN) -> int:
    """Of `n_trials` states with the cart stopped just outside D_good (|x| 2.0-2.05, drifting
    outwards at up to 0.2 m/s, the pole upright), how many the deterministic policy brings back
    inside D_good within `within` steps. This is where agents leave D_good in episodes they
    otherwise balance; a supervisor that balances the pole there but leaves the cart at the
    edge never hands back (SPEC 3 hands back on the first step inside)."""
    rng = np.random.default_rng(seed)
    sign = rng.choice([-1.0, 1.0], n_trials)
    s = np.stack([sign * rng.uniform(2.0, 2.05, n_trials), sign * rng.uniform(0.0, 0.2, n_trials),
                  rng.uniform(-0.02, 0.02, n_trials), rng.uniform(-0.1, 0.1, n_trials)], axis=1)
    _, back = rollout(lambda x, t: act_fn(params, x), jnp.asarray(s, jnp.float32), within)
    return int(jnp.sum(back <= within))


UPRIGHT_TRIALS, UPRIGHT_SCALE = 1000, 0.05


def upright_effort(act_fn, params, n_trials: int = UPRIGHT_TRIALS, seed: int = 99, scale: float = UPRIGHT_SCALE) -> float:
    """Mean |action| over `n_trials` states drawn uniformly within `scale` of D_good's half-widths
    around upright, where a balancing controller has almost nothing to do. A smooth one (the LQR:
    0.16) answers small states with small forces; a bang-bang one pushes hard either way (the
    first shipped expert: 1.0). It is what an agent that learns from the supervisor's actions
    has to imitate there."""
    d = SPEC_D_GOOD
    half = np.array([d.x, d.x_dot, d.theta, d.theta_dot], np.float32) * scale
    s = np.random.default_rng(seed).uniform(-1.0, 1.0, (n_trials, 4)).astype(np.float32) * half
    return round(float(jnp.mean(jnp.abs(act_fn(params, jnp.asarray(s))))), 3)


def expert_report(act_fn, params, trials: int = 100, noise_std: float = 0.0, noise_form: str = "additive") -> dict:
    """The four checks of an expert, under one set of names (`reil expert check`, the trainer's
    targets and record, `experiments/train_authors_expert.py`): how many of `trials` resets it
    balances for 3000 steps and how many of the edge-of-D_good states it keeps up, both under
    the protocol's exploration noise if given (the take-over states: can the supervisor itself
    still save the pole from there?); how promptly it hands back a cart parked at the edge; how
    hard it pushes near upright, which is what its labels ask an imitating agent to learn there.
    The last two are deterministic."""
    noise = dict(noise_std=noise_std, noise_form=noise_form)
    return {"trials": trials, "noise": noise_std, "noise_form": noise_form,
            "balanced_3000_steps": balance_successes(act_fn, params, trials, **noise),
            "edge_trials": EDGE_TRIALS, "edge_recovered": recoveries(act_fn, params, **noise),
            "parked_trials": PARKED_TRIALS,
            f"parked_handed_back_within_{PARKED_WITHIN}": parked_handbacks(act_fn, params),
            "upright_scale": UPRIGHT_SCALE, "upright_mean_abs_action": upright_effort(act_fn, params)}


def train_cartpole_expert(out: str | Path, seed: int = 0, max_steps: int = 150_000, target: int = 99,
                          eval_every: int = 2_000, recover_target: int = 150, parked_target: int = PARKED_TARGET,
                          overrides: dict | None = None, upright_target: float | None = None, log=print) -> dict:
    """Train until the expert meets the three targets or `max_steps` run out; the best checkpoint
    so far is at `out` either way. `overrides` change fields of `EXPERT_TD3` (or any other
    `ReILConfig` field); the checkpoint records the settings it was trained with.
    `upright_target`, if given, is a fourth target: a mean |action| near upright
    (`upright_effort`) of at most this much, for an expert whose labels are smooth there. The
    default, None, leaves it out, as SPEC 3 does; smoothness showed no effect on ReIL where
    driving was equal, and our recipe did not meet 0.3 in 150,000 steps (docs/results/cartpole,
    "Driving or smoothness?")."""
    if upright_target is not None and not 0.0 < upright_target <= 1.0:
        raise ValueError(f"the upright target is a mean |action| in (0, 1], got {upright_target}")
    from reil.interaction.train import make_learner

    env = gym.make("reil/ContinuousCartPole-v0")
    td3 = {**EXPERT_TD3, **(overrides or {})}
    config = make_config("reil-only-rl", "cartpole", **td3)
    learner = make_learner(config, env)
    online = OnlineLearner(learner, seed)
    sup = NoSupervisor()
    t0, steps, ep, next_eval, best = time.perf_counter(), 0, 0, eval_every, -1
    act_fn = learner.actor_net.apply
    noise = StepNoise(seed, learner.act_dim)
    result = {}
    while steps < max_steps:
        e = run_episode(env, online.policy, sup, seed=episode_seed(seed, ep), noise=noise,
                        noise_std=config.exploration_noise, max_steps=max_steps - steps, on_step=online.observe,
                        reset_options=WIDE_RESET if ep % 2 else None)
        steps += len(e)
        ep += 1
        if steps >= next_eval:
            next_eval = steps + eval_every
            report = expert_report(act_fn, online.state.actor)
            ok, rec = report["balanced_3000_steps"], report["edge_recovered"]
            parked = report[f"parked_handed_back_within_{PARKED_WITHIN}"]
            log(f"step {steps} episode {ep} last length {len(e)} balanced {ok}/100 recovered {rec}/{EDGE_TRIALS} "
                f"parked handed back {parked}/{PARKED_TRIALS} upright effort {report['upright_mean_abs_action']}")
            smooth = upright_target is None or report["upright_mean_abs_action"] <= upright_target
            done = ok >= target and rec >= recover_target and parked >= parked_target and smooth
            score = ok + rec + parked
            # keep the best so far (what a run that never meets the targets leaves behind), and
            # always the one that meets them, which ends the run
            if score > best or done:
                best = max(best, score)
                result = {"env_steps": steps, "episodes": ep, **report, "met_targets": done, "seed": seed}
                save_policy(out, online.state.actor, actor_meta(learner.actor_net, trained_with={
                    "command": f"reil expert train cartpole --seed {seed}"
                    + "".join(f" --set {k}={json.dumps(v)}" for k, v in (overrides or {}).items())
                    + (f" --upright-target {upright_target}" if upright_target is not None else ""),
                    **result, "upright_target": upright_target, "td3": td3}))
            if done:
                break
    result["wall_time_s"] = round(time.perf_counter() - t0, 1)
    return result


def write_lqr_expert(out: str | Path) -> dict:
    """The saturated LQR controller of `reil.experts.recoverability` as an expert checkpoint:
    an actor without hidden layers whose one linear layer is `-K` and whose output is clipped,
    so `clip(-K s, -1, 1)` exactly. Not SPEC 3's supervisor (that is a TD3 expert); a model-based
    one for diagnostics (does a prompter supervisor close the gap to the paper?) and for users who
    want a supervisor without training one. Being a checkpoint, it goes wherever an expert goes
    (`--expert PATH`, `reil expert check --path PATH`) and results record its SHA-256."""
    gain = np.asarray(lqr_gain(), np.float32)  # (act_dim, obs_dim)
    params = {"params": {"MLP_0": {"TorchDense_0": {"kernel": -gain.T, "bias": np.zeros(gain.shape[0], np.float32)}}}}
    record = {"controller": "saturated discrete LQR of the Euler step linearised at upright",
              "Q_diag": list(LQR_WEIGHTS[0]), "R": LQR_WEIGHTS[1], "gain": gain.tolist()}
    actor = Actor(act_dim=int(gain.shape[0]), hidden=(), squash="clip", low=-1.0, high=1.0)
    save_policy(out, params, actor_meta(actor, trained_with={"command": "reil expert lqr cartpole", **record}))
    return record
