"""`reil train --offline DATASET`: the paper's offline mode - no environment, no supervisor.

CartPole: the replay memory is filled with every row of a dataset recorded by `reil record`
or `reil teleop` (`f_demo` / `f_demo_next` from the step infos, so the ReIL flags and rewards
are computed exactly as online), then the learner runs its updates and a run directory with a
checkpoint is written that `reil eval RUN_DIR` runs. Update budget: the online ratio carried
over, `updates_per_step` x rows (CartPole's U/S), or where that is 0 `epochs_per_episode`
passes of minibatches over the memory.

Navigation (datasets of `reil record nav-oa|nav-th` / `reil teleop nav`):
`reil.protocols.nav.train_offline_dataset` packs the episodes into the sequence memory, trains a
fresh learner `--epochs` passes and writes the protocol's run directory, which `reil eval`
evaluates and `reil teleop nav --run-dir` / `reil record nav-TASK --run-dir` continue.

Any other Minari dataset with `Box` spaces trains too (`adopt_plain`): without reil's
intervention infos every step reads as the supervisor's (`f_demo` = 1), so the learner trains as
behaviour cloning on all steps (said on stderr, one line). Its task is the one named
(`reil train TASK --offline DATASET`), else the one whose environment made it (its `env_spec`);
spaces that do not fit the task are refused in one line.
"""
from __future__ import annotations

import math
import time

import numpy as np

from reil.errors import UserError, config_overrides, user_errors

CHUNK = 1000  # updates per compiled call (and per metrics row)
NAV_EPOCHS = 20  # offline passes over a navigation dataset (`reil bench nav` uses 100 on pooled runs)


def add_offline_args(p) -> None:
    """`reil train --offline`'s options for navigation datasets (the navigation learner's options
    themselves are `reil train`'s, shared with online navigation training)."""
    from reil.protocols.nav_settings import MEMORY_CAPACITY

    p.add_argument("--epochs", type=int, default=None,
                   help=f"navigation datasets: offline passes over the sequence memory (unset: {NAV_EPOCHS})")
    p.add_argument("--memory", type=int, default=None,
                   help=f"navigation datasets: sequence memory capacity of the run directory (at least the episodes; "
                        f"unset: {MEMORY_CAPACITY})")


def offline_updates(config, rows: int) -> int:
    if config.updates_per_step > 0:
        return config.updates_per_step * rows
    return config.epochs_per_episode * math.ceil(rows / config.batch_size)


def memory_from_transitions(tr, capacity: int, ask_cut: bool = True):
    """A full `ReplayBuffer` holding the dataset's rows in order; `ask_cut` as online (a step
    before an asked take-over is cut only with `ask_cut`), read from the dataset's `asked` info."""
    import jax.numpy as jnp

    from reil.algorithms.flags import learner_f_demo_next
    from reil.data.buffer import Batch, ReplayBuffer

    n = len(tr)
    f = np.float32

    def pad(x):
        x = np.asarray(x, f).reshape(n, -1) if x.ndim > 1 else np.asarray(x, f)
        out = np.zeros((capacity, *x.shape[1:]), f)
        out[:n] = x
        return jnp.asarray(out)

    data = Batch(obs=pad(tr.obs.reshape(n, -1)), action=pad(tr.action), r_task=pad(tr.r_task),
                 next_obs=pad(tr.next_obs.reshape(n, -1)), terminated=pad(tr.terminated), f_demo=pad(tr.f_demo),
                 f_demo_next=pad(learner_f_demo_next(tr.f_demo_next, tr.asked, ask_cut)))
    demo = np.flatnonzero(tr.f_demo > 0).astype(np.int32)
    demo_idx = np.zeros(capacity, np.int32)
    demo_idx[:len(demo)] = demo
    i32 = lambda v: jnp.asarray(v, jnp.int32)  # noqa: E731
    return ReplayBuffer(data, i32(n), i32(n % capacity), jnp.asarray(demo_idx), i32(len(demo)), i32(len(demo) % capacity))


def train_offline(dataset, algo: str = "reil", seed: int = 0, run_dir=None, overrides: dict | None = None,
                  progress: bool = False, transitions=None) -> dict:
    import jax

    from reil.algorithms.config import make_config
    from reil.data.dataset import DatasetError, load_transitions
    from reil.data.rundir import RunDir
    from reil.interaction.online import OnlineLearner
    from reil.interaction.progress import ProgressBar
    from reil.interaction.seeding import offline_key, pretrain_key
    from reil.interaction.train import default_run_dir, make_learner
    from reil.tasks import TASKS

    import gymnasium as gym

    import reil

    tr = load_transitions(dataset) if transitions is None else transitions
    task_name = tr.meta["reil"].get("task")
    if task_name not in TASKS or TASKS[task_name].family == "nav":
        raise DatasetError(f"dataset {dataset!r} holds task {task_name!r}; this path trains "
                           f"{', '.join(n for n, t in TASKS.items() if t.family != 'nav')} (navigation: `reil.protocols.nav.train_offline_dataset`)")
    task = TASKS[task_name]
    env = gym.make(task.env_id)
    if tuple(env.observation_space.shape) != tuple(tr.obs.shape[1:]) or tuple(env.action_space.shape) != tuple(tr.action.shape[1:]):
        raise DatasetError(f"dataset {dataset!r} does not match {task.env_id}: observations {tr.obs.shape[1:]}, "
                           f"actions {tr.action.shape[1:]}")
    if not (np.all(np.isfinite(tr.obs)) and np.all(np.isfinite(tr.action)) and np.all(np.isin(tr.f_demo, (0, 1)))):
        raise DatasetError(f"dataset {dataset!r} holds non-finite observations/actions or f_demo outside {{0, 1}}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    overrides = dict(overrides or {})
    config = make_config(algo, task.family, **overrides)
    if config.pretrain_demo_steps:
        # offline, the dataset is the demonstration data: no separate collection phase
        config = config.replace(pretrain_demo_steps=0)
    # the whole dataset must fit: a ring would silently drop its first rows
    config = config.replace(buffer_capacity=max(config.buffer_capacity, len(tr)))
    n_updates = offline_updates(config, len(tr))
    learner = make_learner(config, env)  # the replay memory's size limit, before the run directory is made
    env.close()
    path = run_dir if run_dir is not None else default_run_dir(task.name, f"{algo}-offline", seed)
    rd = RunDir.create(path, {"task": task.name, "algo": algo, "seed": int(seed), "budget": len(tr),
                              "config": config.to_dict(), "reil_version": reil.__version__,
                              "offline": {"dataset": str(dataset), "episodes": tr.episodes, "rows": len(tr),
                                          "updates": n_updates, "intervention_infos": bool(tr.intervention)}})
    online = OnlineLearner(learner, seed)
    buffer = memory_from_transitions(tr, config.buffer_capacity, config.ask_cut)
    state = online.state
    t0 = time.perf_counter()
    if config.pretrain_updates:
        state, _ = learner.pretrain_bc(state, buffer, pretrain_key(seed),
                                       config.pretrain_updates)
    done = 0
    key = offline_key(seed)
    # the first chunk compiles the update (10-30 s on a laptop core) before the bar moves
    bar = ProgressBar(n_updates, "updates", enabled=progress, description="compiling the learner")
    while done < n_updates:
        n = min(CHUNK, n_updates - done)
        state, metrics = learner.train(state, buffer, jax.random.fold_in(key, done), n)
        done += n
        m = {k: float(v) for k, v in metrics.items()}
        if not all(math.isfinite(v) for v in m.values()):
            bar.close()
            rd.close()
            raise UserError(f"a loss became NaN/inf after {done} offline updates; training stopped")
        rd.append_metrics({"updates": done, "wall_time_s": time.perf_counter() - t0, **m})
        rd.log_scalars(m, done)
        bar.update(done, f"offline {task.name} {algo}")
    bar.close()
    counters = {"episodes": tr.episodes, "env_steps": len(tr), "supervised_steps": int(tr.f_demo.sum()),
                "wall_time_s": time.perf_counter() - t0, "success": False, "pretrain_steps": 0,
                "offline_updates": done}
    rd.save_checkpoint((state, buffer), counters)
    summary = {"task": task.name, "algo": algo, "seed": int(seed), "offline": True, "dataset": str(dataset),
               "episodes": tr.episodes, "rows": len(tr), "supervised_steps": counters["supervised_steps"],
               "updates": done, "wall_time_s": round(counters["wall_time_s"], 3), "run_dir": str(rd.path)}
    rd.write_summary(summary)
    rd.close()
    return summary


def adopt_plain(tr, dataset, task_name: str | None):
    """A plain Minari dataset (no intervention infos) as data of a task: `task_name`, else the task
    whose environment id is the dataset's `env_spec` id. Its observation and action shapes must be
    the task environment's (and navigation frames uint8). Returns `tr` with `meta["reil"]["task"]`."""
    import sys

    from reil.data.dataset import DatasetError
    from reil.tasks import TASKS, get_task

    env_id = tr.meta["reil"].get("env_id")
    if task_name is not None:
        task = get_task(task_name)
    else:
        task = next((t for t in TASKS.values() if env_id is not None and t.env_id == env_id), None)
        if task is None:
            raise DatasetError(f"dataset {dataset!r} has no reil intervention infos and was made on "
                               f"{env_id or 'an unnamed environment'}, which no task runs; name the task: "
                               f"reil train TASK --offline {dataset}")
    env = task.make_env()
    try:
        obs_space, act_space = env.observation_space, env.action_space
    finally:
        env.close()
    want = (tuple(obs_space.shape or ()), tuple(act_space.shape or ()))
    have = (tuple(tr.obs.shape[1:]), tuple(tr.action.shape[1:]))
    nav = task.family == "nav"
    if want != have or (nav and tr.obs.dtype != np.uint8):
        raise DatasetError(f"dataset {dataset!r} does not fit task {task.name}: observations {have[0]} "
                           f"{tr.obs.dtype}, actions {have[1]}; {task.env_id} has observations {want[0]} "
                           f"{obs_space.dtype}, actions {want[1]}")
    print(f"reil train: dataset {dataset} has no reil intervention infos: every step counts as the supervisor's "
          f"(f_demo = 1), so {task.name} trains as behaviour cloning on all {len(tr)} steps", file=sys.stderr)
    tr.meta["reil"]["task"] = task.name
    return tr


def run_offline(args) -> int:
    """The `reil train --offline DATASET` handler."""
    from reil.data.dataset import DatasetError, load_transitions
    from reil.tasks import TASKS

    if getattr(args, "resume", None):
        raise UserError("--offline trains from a dataset; it cannot be combined with --resume")
    with user_errors():
        try:
            tr = load_transitions(args.offline, plain=True)
            named = getattr(args, "task", None)
            if not tr.intervention:
                tr = adopt_plain(tr, args.offline, named)
            elif named is not None and named != tr.meta["reil"].get("task"):
                raise UserError(f"dataset {args.offline} holds task {tr.meta['reil'].get('task')!r}, not {named!r}")
            if TASKS.get(tr.meta["reil"].get("task")) is not None and TASKS[tr.meta["reil"]["task"]].family == "nav":
                return _run_offline_nav(args, tr)
            from reil.protocols.nav_settings import given_nav_options

            if given_nav_options(args):
                raise UserError(f"{', '.join(given_nav_options(args))}: navigation options, and this is a "
                                f"{tr.meta['reil'].get('task')} dataset")
            if getattr(args, "epochs", None) is not None:
                raise UserError("--epochs is for navigation datasets; CartPole's budget is "
                                "--set updates_per_step=N (or epochs_per_episode)")
            if getattr(args, "memory", None) is not None:
                raise UserError("--memory is for navigation datasets; a CartPole replay memory holds the whole "
                                "dataset (--set buffer_capacity=N for more)")
            s = train_offline(args.offline, args.algo, args.seed, args.run_dir,
                              getattr(args, "overrides", None) or config_overrides(args.config, args.set),
                              progress=not args.no_progress, transitions=tr)
        except DatasetError as e:
            raise UserError(str(e)) from None
    rate = s["updates"] / s["wall_time_s"] if s["wall_time_s"] > 0 else 0.0
    print(f"offline {s['task']} {s['algo']} seed {s['seed']}: {s['rows']} rows from {s['episodes']} episodes "
          f"({s['supervised_steps']} supervised) | {s['updates']} updates | {s['wall_time_s']:.1f} s "
          f"({rate:,.0f} updates/s) | "
          f"run directory {s['run_dir']}")
    return 0


def _run_offline_nav(args, tr) -> int:
    from reil.interaction.train import default_run_dir
    from reil.protocols.nav import MEMORY_CAPACITY, nav_settings, train_offline_dataset

    epochs = NAV_EPOCHS if args.epochs is None else args.epochs
    memory = MEMORY_CAPACITY if args.memory is None else args.memory
    task = tr.meta["reil"]["task"]
    settings = nav_settings(args, default_preset="cpu")  # the sizes `reil record` and `reil teleop` default to
    run_dir = args.run_dir if args.run_dir is not None else default_run_dir(task, f"{args.algo}-offline", args.seed)

    def shown(done, total, metrics):
        print(f"\rupdates {done}/{total}", end="" if done < total else "\n", flush=True)
    s = train_offline_dataset(args.offline, tr, args.algo, args.seed, run_dir, settings, epochs, memory,
                              progress=None if args.no_progress else shown)
    print(f"offline {s['task']} {s['algo']} seed {s['seed']}: {s['episodes']} episodes ({s['successes']} successful, "
          f"{s['supervised_steps']} of {s['rows']} steps supervised) | {s['epochs']} epochs, {s['updates']} updates | "
          f"{s['wall_time_s']:.1f} s | run directory {s['run_dir']}")
    return 0
