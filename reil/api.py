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

__all__ = ["ReIL", "load_policy", "export_policy", "resolve_config"]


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


def load_policy(path: str | Path):
    """The deterministic acting policy of a run directory (`reil.ReIL`, `reil train`, navigation
    runs), of its `checkpoint.msgpack`, of an exported file (`reil export`: `.onnx`, run by
    onnxruntime, or `--format jax`), or of a policy file (`ReIL.save_policy`, the shipped experts).

    MLP policies (CartPole, `reil.ReIL`) are `policy(obs) -> action`, NumPy in and out, one
    observation or a batch. Navigation's sequence policy acts one episode at a time:
    `policy.reset()`, then `policy(obs, f_demo_prev)` per tick (`reil.models.export.SequenceStepPolicy`)."""
    from reil.data.rundir import CHECKPOINT_FILE

    path = Path(path)
    if path.name == CHECKPOINT_FILE and path.is_file():
        path = path.parent
    if path.is_dir():
        rd = RunDir.open(path)
        if _is_nav_run(rd):
            from reil.models.export import program_policy

            return program_policy(run_program(rd), source=str(rd.path))
        return _policy_from_run(rd)
    if not path.exists():
        raise FileNotFoundError(f"no run directory, checkpoint or policy file at {path}")
    from reil.models.export import load_exported, read_jax_record

    if path.suffix.lower() == ".onnx" or read_jax_record(path) is not None:
        return load_exported(path)
    from reil.models.policy import actor_from_meta, load_policy as load_policy_file

    params, meta, _ = load_policy_file(path)
    obs_dim = meta.get("obs_dim") or _obs_dim_of(params)
    return Policy(actor_from_meta(meta), params, obs_dim, meta.get("action_shape"), meta)


def export_policy(run_dir: str | Path, out: str | Path, fmt: str = "onnx", task: str | None = None) -> dict:
    """`reil export`: the acting policy of `run_dir` alone, written to `out` as ONNX or a
    `jax.export` artefact (`reil.models.export`). `task`: for a navigation run of several tasks,
    the one whose demonstration the policy is conditioned on (default its first). Returns the
    metadata written with it."""
    from reil.models.export import FORMATS, export

    if fmt not in FORMATS:  # before anything is read or written
        raise ValueError(f"unknown --format {fmt!r}; choose from {', '.join(FORMATS)}")
    program = run_program(RunDir.open(run_dir), task)
    export(program, out, fmt)
    return program.meta


def _is_nav_run(rd: RunDir) -> bool:
    from reil.protocols.nav import is_nav_run

    return is_nav_run(rd)


def run_program(rd: RunDir, task: str | None = None):
    """The acting policy of a run directory as a `reil.models.export.Program` (what `reil
    export` writes): the MLP actor of `reil train` / `reil.ReIL` runs, or navigation's
    MimeticSNAIL actor conditioned on the run's demonstration of `task`."""
    import reil

    if not rd.checkpoint_path.exists():
        raise RunDirError(f"no checkpoint in {rd.path} (the run stopped before its first episode ended): "
                          "nothing to export")
    run = rd.run
    counters = rd.load_counters()
    meta = {"reil_version": reil.__version__, "task": run["task"], "algo": run["algo"], "seed": int(run["seed"]),
            "source": {"run_dir": str(rd.path), "episodes": int(counters.get("episodes", 0)),
                       "env_steps": int(counters.get("env_steps", 0))}}
    if _is_nav_run(rd):
        return _nav_program(rd, meta, task)
    if task is not None:
        raise ValueError(f"--task picks a navigation run's demonstration; {rd.path} holds task {run['task']!r}")
    from reil.models.export import mlp_program

    obs, act = _run_spaces(rd)  # first: a run of a task unknown here is one line naming what to do
    policy = _policy_from_run(rd)
    meta = {**meta, "observation": obs, "action": act}
    return mlp_program(policy.actor, policy.params, policy.obs_dim, meta)


def _run_spaces(rd: RunDir) -> tuple[dict, dict]:
    """The observation and action metadata of a run's env: its task's env (names where the env
    declares `observation_names` / `action_names`), or the spaces a `reil.ReIL` run recorded."""
    import gymnasium as gym

    from reil.models.export import space_meta
    from reil.tasks import TASKS

    run = rd.run
    if run["task"] in TASKS:
        return _run_spaces_of_task(run["task"])
    rec = run.get("env")
    if rec is None:
        raise RunDirError(f"{rd.path}: cannot export a run of task {run['task']!r}, which is not registered here "
                          "and whose run.json records no spaces; register it (reil.register_task) and export with "
                          "reil.api.export_policy in that process")
    inf = np.full(rec["obs_dim"], np.inf, np.float32)
    obs = space_meta(gym.spaces.Box(-inf, inf, dtype=np.float32), observation=True)
    act = space_meta(gym.spaces.Box(np.asarray(rec["low"], np.float32).reshape(rec["action_shape"]),
                                    np.asarray(rec["high"], np.float32).reshape(rec["action_shape"]), dtype=np.float32))
    return {**obs, "note": "bounds not recorded by reil.ReIL runs"}, act


def _nav_program(rd: RunDir, meta: dict, task: str | None):
    from reil.models.export import sequence_program
    from reil.protocols.nav import NavRun

    run = NavRun(rd, resume=False)
    task = run.tasks[0] if task is None else task.removeprefix("nav-")
    if task not in run.tasks:
        raise ValueError(f"--task {task}: {rd.path} holds task(s) {', '.join(run.tasks)}")
    demo = None if run.settings.demo == "none" else run.demos.get(task)
    obs, act = _run_spaces_of_task(f"nav-{task}")
    meta = {**meta, "task": f"nav-{task}", "observation": obs, "action": act,
            "demo": "none" if demo is None else f"the run's demonstration of {task}, {len(demo['action'])} steps"}
    return sequence_program(run.learner.actor_net, run.state.actor, demo, run.settings.seq_len, meta)


def _run_spaces_of_task(task: str) -> tuple[dict, dict]:
    from reil.models.export import space_meta
    from reil.tasks import TASKS

    env = TASKS[task].make_env()
    try:
        u = env.unwrapped
        return (space_meta(env.observation_space, getattr(u, "observation_names", None), observation=True),
                space_meta(env.action_space, getattr(u, "action_names", None)))
    finally:
        env.close()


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
