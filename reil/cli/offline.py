"""`reil train --offline DATASET`: the paper's offline mode - no environment, no supervisor.

CartPole: the replay memory is filled with every row of a dataset recorded by `reil record`
or `reil teleop` (`f_demo` / `f_demo_next` from the step infos, so the ReIL flags and rewards
are computed exactly as online), then the learner runs its updates and a run directory with a
checkpoint is written that `reil eval RUN_DIR` runs. Update budget: the online ratio carried
over, `updates_per_step` x rows (CartPole's U/S), or where that is 0 `epochs_per_episode`
passes of minibatches over the memory.

Navigation (datasets of `reil record nav` / `reil teleop nav`): each episode of the dataset, in
order, is packed into one sequence of the sequence memory with the demonstration that
`nav_online`'s rule gives it (`--demo last-success`: the latest earlier successful episode of
the dataset, as executed - what the recording agent was conditioned on; `none`: no
demonstration). Success is read from the rewards: the nav environments end a successful
episode with `terminated` and the success reward `2 / (1 - gamma)` > 1 (every other step
earns 1). Then `nav_online.train_offline` trains a fresh learner `--epochs` passes over the
memory, and a navigation run directory (`reil.teleop.nav`'s layout: `nav` block, checkpoint of
learner state, current demonstration and memory) is written, which `reil eval` evaluates and
`reil teleop nav --run-dir` / `reil record nav --run-dir` continue.
"""
from __future__ import annotations

import math
import time

import numpy as np

from reil.cli.common import parse_overrides, user_errors
from reil.cli.main import UserError

CHUNK = 1000  # updates per compiled call (and per metrics row)
NAV_EPOCHS = 20  # offline passes over a navigation dataset (`reil bench nav` uses 100 on pooled runs)


def add_offline_args(p) -> None:
    """`reil train`'s options for navigation datasets (the learner sizes of `reil record nav`)."""
    from reil.cli.teleop import add_nav_learner_args

    p.add_argument("--epochs", type=int, default=None,
                   help=f"navigation datasets: offline passes over the sequence memory (unset: {NAV_EPOCHS})")
    add_nav_learner_args(p)


def offline_updates(config, rows: int) -> int:
    if config.updates_per_step > 0:
        return config.updates_per_step * rows
    return config.epochs_per_episode * math.ceil(rows / config.batch_size)


def memory_from_transitions(tr, capacity: int):
    """A full `ReplayBuffer` holding the dataset's rows in order."""
    import jax.numpy as jnp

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
                 f_demo_next=pad(tr.f_demo_next))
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
    from reil.interaction.seeding import learner_key
    from reil.interaction.train import default_run_dir, make_learner
    from reil.tasks import TASKS

    import gymnasium as gym

    import reil

    tr = load_transitions(dataset) if transitions is None else transitions
    task_name = tr.meta["reil"].get("task")
    if task_name not in TASKS or TASKS[task_name].family == "nav":
        raise DatasetError(f"dataset {dataset!r} holds task {task_name!r}; this path trains "
                           f"{', '.join(n for n, t in TASKS.items() if t.family != 'nav')} (navigation: `train_offline_nav`)")
    task = TASKS[task_name]
    env = gym.make(task.env_id)
    if tuple(env.observation_space.shape) != tuple(tr.obs.shape[1:]) or tuple(env.action_space.shape) != tuple(tr.action.shape[1:]):
        raise DatasetError(f"dataset {dataset!r} does not match {task.env_id}: observations {tr.obs.shape[1:]}, "
                           f"actions {tr.action.shape[1:]}")
    if not (np.all(np.isfinite(tr.obs)) and np.all(np.isfinite(tr.action)) and np.all(np.isin(tr.f_demo, (0, 1)))):
        raise DatasetError(f"dataset {dataset!r} holds non-finite observations/actions or f_demo outside {{0, 1}}")
    overrides = dict(overrides or {})
    config = make_config(algo, task.family, **overrides)
    if config.pretrain_demo_steps:
        # offline, the dataset is the demonstration data: no separate collection phase
        config = config.replace(pretrain_demo_steps=0)
    # the whole dataset must fit: a ring would silently drop its first rows
    config = config.replace(buffer_capacity=max(config.buffer_capacity, len(tr)))
    n_updates = offline_updates(config, len(tr))
    path = run_dir if run_dir is not None else default_run_dir(task.name, f"{algo}-offline", seed)
    rd = RunDir.create(path, {"task": task.name, "algo": algo, "seed": int(seed), "budget": len(tr),
                              "config": config.to_dict(), "reil_version": reil.__version__,
                              "offline": {"dataset": str(dataset), "episodes": tr.episodes, "rows": len(tr),
                                          "updates": n_updates}})
    learner = make_learner(config, env)
    env.close()
    online = OnlineLearner(learner, seed)
    buffer = memory_from_transitions(tr, config.buffer_capacity)
    state = online.state
    t0 = time.perf_counter()
    if config.pretrain_updates:
        state, _ = learner.pretrain_bc(state, buffer, jax.random.fold_in(learner_key(seed), -1 & 0x7FFFFFFF),
                                       config.pretrain_updates)
    done = 0
    key = jax.random.fold_in(learner_key(seed), 0x0FF)
    while done < n_updates:
        n = min(CHUNK, n_updates - done)
        state, metrics = learner.train(state, buffer, jax.random.fold_in(key, done), n)
        done += n
        m = {k: float(v) for k, v in metrics.items()}
        if not all(math.isfinite(v) for v in m.values()):
            rd.close()
            raise UserError(f"a loss became NaN/inf after {done} offline updates; training stopped")
        rd.append_metrics({"updates": done, "wall_time_s": time.perf_counter() - t0, **m})
        rd.log_scalars(m, done)
        if progress:
            print(f"\rupdates {done}/{n_updates}", end="", flush=True)
    if progress:
        print()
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


def nav_episodes(dataset, tr) -> list[tuple[dict, bool]]:
    """The dataset's episodes as `nav_online.episode_record` dicts, with their success."""
    import minari

    from reil.data.dataset import DatasetError, locate

    ds = minari.MinariDataset(locate(dataset).data_path)
    lengths = [int(m["total_steps"]) for m in ds.storage.get_episode_metadata(ds.episode_indices)]
    if sum(lengths) != len(tr) or len(lengths) != tr.episodes:
        raise DatasetError(f"dataset {dataset!r}: episode lengths {sum(lengths)} do not add up to {len(tr)} rows")
    out, start = [], 0
    for n in lengths:
        e = slice(start, start + n)
        rec = dict(obs=np.concatenate([tr.obs[e], tr.next_obs[start + n - 1:start + n]]),
                   action=tr.action[e].astype(np.float32), r_task=tr.r_task[e].astype(np.float32),
                   terminated=tr.terminated[e].astype(np.float32), f_demo=tr.f_demo[e].astype(np.float32),
                   f_s=tr.f_s[e].astype(np.float32))
        out.append((rec, bool(tr.terminated[start + n - 1] and tr.r_task[start + n - 1] > 1.0)))
        start += n
    return out


def train_offline_nav(dataset, tr, algo: str, seed: int, run_dir, settings, epochs: int,
                      memory_capacity: int, progress: bool = False) -> dict:
    """Navigation: dataset episodes -> sequence memory -> `nav_online.train_offline` -> a
    navigation run directory (see the module docstring)."""
    import jax

    from reil.algorithms.sequence import pack_sequence, sequence_memory_add
    from reil.data.dataset import DatasetError
    from reil.interaction.nav_online import OBS_SHAPE, next_demo, offline_updates, train_offline as nav_train_offline
    from reil.interaction.train import default_run_dir
    from reil.teleop.nav import NavLearning, new_nav_run

    task = tr.meta["reil"].get("task")
    if epochs < 0:
        raise ValueError(f"--epochs must be >= 0, got {epochs}")
    if tuple(tr.obs.shape[1:]) != OBS_SHAPE or tr.obs.dtype != np.uint8 or tuple(tr.action.shape[1:]) != (2,):
        raise DatasetError(f"dataset {dataset!r} does not hold navigation frames {OBS_SHAPE} uint8 and (v, omega) "
                           f"actions: observations {tr.obs.shape[1:]} {tr.obs.dtype}, actions {tr.action.shape[1:]}")
    if not (np.all(np.isfinite(tr.action)) and np.all(np.isin(tr.f_demo, (0, 1)))):
        raise DatasetError(f"dataset {dataset!r} holds non-finite actions or f_demo outside {{0, 1}}")
    episodes = nav_episodes(dataset, tr)
    longest = max(len(rec["action"]) for rec, _ in episodes)
    if longest > settings.max_steps:
        raise DatasetError(f"dataset {dataset!r} has an episode of {longest} steps; sequences hold {settings.max_steps}")
    path = run_dir if run_dir is not None else default_run_dir(task, f"{algo}-offline", seed)
    rd = new_nav_run(task, algo, seed, path, settings, max(memory_capacity, len(episodes)))
    nav = NavLearning(rd)  # fresh: the empty memory and the checkpoint layout of teleop / record runs
    memory, demo = nav.memory, None
    for rec, success in episodes:
        memory = sequence_memory_add(memory, pack_sequence(demo, rec, settings.seq_len))
        demo = next_demo(settings, demo, rec, success)
    def shown(done, total, metrics):
        print(f"\rupdates {done}/{total}", end="" if done < total else "\n", flush=True)
    learner, state, wall_s = nav_train_offline(algo, memory, epochs, seed, settings,
                                               progress=shown if progress else None)
    if not all(bool(np.all(np.isfinite(x))) for x in jax.tree.leaves(jax.device_get(state.actor))):
        rd.close()
        raise UserError(f"a loss became NaN/inf during {epochs} offline epochs; no checkpoint written")
    nav.state, nav.memory, nav.demo = state, memory, demo
    updates = offline_updates(learner, len(episodes), epochs)
    counters = {"episodes": len(episodes), "env_steps": len(tr), "supervised_steps": int(tr.f_demo.sum()),
                "wall_time_s": wall_s, "success": False, "pretrain_steps": 0, "demo_len": nav.demo_len(),
                "offline_epochs": int(epochs), "offline_updates": int(updates)}
    saved = nav.saved()
    rd.save_checkpoint((saved.state, saved.buffer), counters)  # the tuple `end_episode` saves
    summary = {"task": task, "algo": algo, "seed": int(seed), "offline": True, "dataset": str(dataset),
               "episodes": len(episodes), "successes": sum(s for _, s in episodes), "rows": len(tr),
               "supervised_steps": counters["supervised_steps"], "epochs": int(epochs), "updates": int(updates),
               "demo_len": nav.demo_len(), "wall_time_s": round(wall_s, 3), "run_dir": str(rd.path)}
    rd.write_summary(summary)
    rd.close()
    return summary


def run_offline(args) -> int:
    """The `reil train --offline DATASET` handler."""
    from reil.data.dataset import DatasetError, load_transitions
    from reil.tasks import TASKS

    if getattr(args, "resume", None):
        raise UserError("--offline trains from a dataset; it cannot be combined with --resume")
    with user_errors():
        try:
            tr = load_transitions(args.offline)
            if TASKS.get(tr.meta["reil"].get("task")) is not None and TASKS[tr.meta["reil"]["task"]].family == "nav":
                return _run_offline_nav(args, tr)
            if getattr(args, "epochs", None) is not None:
                raise UserError("--epochs is for navigation datasets; CartPole's budget is "
                                "--set updates_per_step=N (or epochs_per_episode)")
            s = train_offline(args.offline, args.algo, args.seed, args.run_dir, parse_overrides(args.set),
                              progress=not args.no_progress, transitions=tr)
        except DatasetError as e:
            raise UserError(str(e)) from None
    print(f"offline {s['task']} {s['algo']} seed {s['seed']}: {s['rows']} rows from {s['episodes']} episodes "
          f"({s['supervised_steps']} supervised) | {s['updates']} updates | {s['wall_time_s']:.1f} s | "
          f"run directory {s['run_dir']}")
    return 0


def _run_offline_nav(args, tr) -> int:
    from reil.cli.teleop import nav_settings

    if args.set:
        raise UserError("--set is not available for navigation; use the learner size options")
    epochs = NAV_EPOCHS if args.epochs is None else args.epochs
    s = train_offline_nav(args.offline, tr, args.algo, args.seed, args.run_dir, nav_settings(args), epochs, args.memory,
                          progress=not args.no_progress)
    print(f"offline {s['task']} {s['algo']} seed {s['seed']}: {s['episodes']} episodes ({s['successes']} successful, "
          f"{s['supervised_steps']} of {s['rows']} steps supervised) | {s['epochs']} epochs, {s['updates']} updates | "
          f"{s['wall_time_s']:.1f} s | run directory {s['run_dir']}")
    return 0
