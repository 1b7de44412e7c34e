"""The public Python API: ReIL on any Gymnasium env with a Box action space, a supervisor made
of functions or a `reil.Supervisor` subclass, and the run directory of `reil train`.

    agent = reil.ReIL(env, supervisor, reward_bounds=(-16.3, 0.0), run_dir="runs/pendulum")
    agent.learn(total_env_steps=20_000)
    policy = reil.load_policy("runs/pendulum"); action = policy(obs)

This module only glues: the run directory, the per-episode bookkeeping and the loop are
`reil.interaction.train`'s (`new_env_run`, `open_learner`, `run_online`, `end_episode`), the
hyper-parameters `reil.algorithms.config.general_config`'s, the learner `reil.algorithms.reil`'s.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from reil.algorithms.config import ReILConfig, general_config
from reil.data.rundir import RunDir, RunDirError
from reil.models.policy import Policy
from reil.supervisors.base import Supervisor

__all__ = ["ReIL", "load_policy", "resolve_config"]


def resolve_config(config: ReILConfig | dict | None, algo: str | None = None,
                   reward_bounds: tuple[float, float] | None = None) -> ReILConfig:
    """`None` or a dict of field overrides: the general family (`general_config`) with
    `reward_bounds`; a `ReILConfig`: itself (it was checked when made)."""
    if isinstance(config, ReILConfig):
        if reward_bounds is not None:
            raise ValueError("reward_bounds derive a general config; a ReILConfig given as config already has "
                             "its r_int (pass config=dict(...) or reil.general_config(reward_bounds=...) instead)")
        if algo is not None and algo != config.algo:
            raise ValueError(f"algo={algo!r} contradicts config.algo={config.algo!r}")
        return config
    if config is None:
        config = {}
    if not isinstance(config, dict):
        raise ValueError(f"config must be a reil.ReILConfig, a dict of its fields or None, got {type(config).__name__}")
    return general_config(algo or "reil", reward_bounds=reward_bounds, **config)


def _as_env(env):
    if isinstance(env, str):
        import gymnasium as gym

        return gym.make(env)
    if not (hasattr(env, "reset") and hasattr(env, "step") and hasattr(env, "action_space")):
        raise ValueError(f"env must be a Gymnasium env or id, got {type(env).__name__}")
    return env


def _as_supervisor(supervisor) -> Supervisor:
    if not all(callable(getattr(supervisor, m, None)) for m in ("reset", "wants_control", "act")):
        raise ValueError(f"supervisor must be a reil.Supervisor (e.g. reil.Supervisor.from_functions(act, "
                         f"takes_over)), got {type(supervisor).__name__}")
    return supervisor


def _env_name(env) -> str:
    spec = getattr(env, "spec", None)
    return getattr(spec, "id", None) or type(getattr(env, "unwrapped", env)).__name__


class ReIL:
    """ReIL on an env object: the agent drives, `supervisor` takes over when it goes wrong.

    `config`: None or a dict of `ReILConfig` fields over the general family (TD3's settings;
    `r_int` and `alpha` derived from `reward_bounds=(low, high)`, the bounds of one step's task
    reward - `general_config`), or a finished `ReILConfig` (e.g. `make_config("reil", "cartpole")`).
    The run directory is created at once (it must not exist or be empty) and is the same as
    `reil train`'s; `success_len`: stop after that many consecutive agent steps (off by default).
    """

    def __init__(self, env, supervisor, config: ReILConfig | dict | None = None, *,
                 reward_bounds: tuple[float, float] | None = None, algo: str | None = None, seed: int = 0,
                 run_dir: str | Path | None = None, name: str | None = None, success_len: int | None = None,
                 progress: bool = False):
        from reil.interaction.train import new_env_run

        env = _as_env(env)
        supervisor = _as_supervisor(supervisor)
        config = resolve_config(config, algo, reward_bounds)
        try:
            rd = new_env_run(env, config, name=name or _env_name(env), seed=int(seed), run_dir=run_dir,
                             success_len=success_len)
        except RunDirError as e:
            if "already exists" in str(e):
                raise RunDirError(f"run directory {run_dir} already exists and is not empty "
                                  "(reil.ReIL.resume(run_dir, env, supervisor) continues it)") from None
            raise
        self._open(rd, env, supervisor, progress)

    @classmethod
    def resume(cls, run_dir: str | Path, env, supervisor, *, progress: bool = False) -> "ReIL":
        """Continue the run in `run_dir` (made by `reil.ReIL`) with `env` (the same spaces) and
        `supervisor`: from its last checkpoint, episodes and steps counting on."""
        from reil.interaction.train import check_env, env_record

        rd = RunDir.open(run_dir)
        recorded = rd.run.get("env")
        if recorded is None:
            raise RunDirError(f"{rd.path} was made by `reil train` (task {rd.run.get('task')!r}); "
                              f"continue it with `reil train --resume {rd.path}`")
        env = _as_env(env)
        check_env(env)
        mine = env_record(env)
        for key in ("obs_dim", "action_shape", "low", "high"):
            if mine[key] != recorded[key]:
                raise ValueError(f"env does not match the run's: {key} {mine[key]} here, {recorded[key]} in {rd.path}")
        self = cls.__new__(cls)
        self._open(rd, env, _as_supervisor(supervisor), progress)
        return self

    def _open(self, rd: RunDir, env, supervisor: Supervisor, progress: bool) -> None:
        from reil.interaction.train import open_learner

        self.rd, self.env, self.supervisor, self.progress = rd, env, supervisor, progress
        self.online, self.counters = open_learner(rd, env)

    # ------------------------------------------------------------------ training
    def learn(self, total_env_steps: int, *, stop_after_episodes: int | None = None,
              progress: bool | None = None) -> dict:
        """Train until the run holds `total_env_steps` environment steps in all (a resumed run
        counts its earlier ones), so calling again with a larger total continues, and the same
        script re-run on a resumed run directory finishes that run. An episode the total cuts
        short ends there; the next `learn` starts a new one. Returns the run's summary."""
        from reil.interaction.train import run_online, set_budget

        total = int(total_env_steps)
        if total < 1:
            raise ValueError(f"total_env_steps must be >= 1, got {total_env_steps}")
        if total != int(self.rd.run["budget"]):
            set_budget(self.rd, total)
        return run_online(self.rd, self.env, self.supervisor, self.online, self.counters, budget=total,
                          success_len=self.rd.run.get("success_len"), progress=self.progress if progress is None
                          else progress, stop_after_episodes=stop_after_episodes)

    # ------------------------------------------------------------------ results
    @property
    def run_dir(self) -> Path:
        return self.rd.path

    @property
    def config(self) -> ReILConfig:
        return self.online.learner.config

    @property
    def policy(self) -> Policy:
        """The current deterministic actor as `policy(obs) -> action` (a snapshot: it does not
        follow later `learn` calls)."""
        learner = self.online.learner
        return Policy(learner.actor_net, self.online.state.actor, learner.obs_dim,
                      tuple(self.env.action_space.shape))

    def save_policy(self, path: str | Path) -> Path:
        """Write the actor alone (`reil.models.policy` format: msgpack + JSON sidecar);
        `reil.load_policy(path)` reads it back."""
        from reil.models.policy import actor_meta, save_policy

        learner = self.online.learner
        path = Path(path)
        save_policy(path, self.online.state.actor,
                    actor_meta(learner.actor_net, obs_dim=learner.obs_dim,
                               action_shape=list(self.env.action_space.shape), trained_with=str(self.rd.path)))
        return path


def load_policy(path: str | Path) -> Policy:
    """The deterministic actor of a run directory's checkpoint (`reil.ReIL`, `reil train`) or of
    a policy file (`ReIL.save_policy`, the shipped experts) as `policy(obs) -> action`."""
    path = Path(path)
    if path.is_dir():
        return _policy_from_run(RunDir.open(path))
    from reil.models.policy import actor_from_meta, load_policy as load_policy_file

    params, meta, _ = load_policy_file(path)
    obs_dim = meta.get("obs_dim") or _obs_dim_of(params)
    return Policy(actor_from_meta(meta), params, obs_dim, meta.get("action_shape"), meta)


def _policy_from_run(rd: RunDir) -> Policy:
    import flax.serialization
    import jax

    from reil.models.mlp import Actor

    run = rd.run
    config = ReILConfig.from_dict(run["config"])
    env = run.get("env")
    if env is None:  # a `reil train` run records its task, not the spaces
        from reil.tasks import get_task

        made = get_task(run["task"]).make_env()
        try:
            from reil.interaction.train import env_record

            env = env_record(made)
        finally:
            made.close()
    act_dim = int(np.prod(env["action_shape"]))
    actor = Actor(act_dim, config.hidden, config.activation, config.squash, tuple(env["low"]), tuple(env["high"]))
    # Only the actor is restored; the optimiser states, critics and replay memory in the same
    # file are decoded (msgpack cannot skip them) but never given a template or kept.
    tree = rd._payload()["tree"]
    try:
        sd = tree["0"]["actor"]
        obs = jax.ShapeDtypeStruct((1, env["obs_dim"]), np.float32)
        template = jax.eval_shape(actor.init, jax.random.PRNGKey(0), obs)
        params = flax.serialization.from_state_dict(template, sd)
        jax.tree.map(lambda t, x: _same_shape(t, x, rd), template, params)
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, RunDirError):
            raise
        raise RunDirError(f"{rd.checkpoint_path} holds no MLP actor of this run's config "
                          f"({type(e).__name__}: {e}); load_policy reads reil.ReIL and `reil train` runs") from None
    params = jax.tree.map(np.asarray, params)
    return Policy(actor, params, env["obs_dim"], tuple(env["action_shape"]),
                  {"run_dir": str(rd.path), "task": run["task"], "algo": run["algo"]})


def _same_shape(t, x, rd: RunDir):
    if tuple(t.shape) != tuple(np.shape(x)):
        raise RunDirError(f"{rd.checkpoint_path}: actor array of shape {np.shape(x)}, the run's config "
                          f"gives {tuple(t.shape)}")
    return x


def _obs_dim_of(params) -> int:
    try:
        return int(np.shape(params["params"]["MLP_0"]["TorchDense_0"]["kernel"])[0])
    except (KeyError, TypeError, IndexError):
        raise ValueError("policy file has no obs_dim and no first layer to read it from") from None
