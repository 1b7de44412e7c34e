"""CartPole table of the paper: every algorithm x seed on the engine of `reil train cartpole`.

`reil bench cartpole [--seeds 20] [--algos reil,reil-only-rl,hg-dagger,iarl] [--out DIR]
[--budget 50000] [--profile paper|authors] [--ray [ADDRESS] | --jobs N]` cuts the table into tasks,
an algorithm x `--seeds-per-task` seeds each, and runs each task's seeds side by side on the engine
(`reil.protocols.cartpole`: `vmap` over seeds, `lax.scan` over environment steps and over the U/S
updates), in chunks of `--chunk` steps, until every run has succeeded or used its budget;
`--seeds 1 --first-seed S` is `reil train cartpole --seed S`, run for run. The tasks run one after
the other in this process, or as Ray tasks (`--ray`, `--jobs N`: `reil.bench.parallel`) with the
same runs.

After every chunk a task's checkpoint (its batched state and episodes so far, `TaskBook`) is
written to `--out/checkpoints/TASK.msgpack`, and a finished task's runs to `TASK.json`; once all
tasks of an algorithm are done, `results.json`, `table.md` and `supervised_vs_performance.png` are
rewritten (`reil.bench.report`) and the algorithm's checkpoints removed. `--resume` keeps the
finished algorithms and continues every other task from its last chunk, exactly. It prints a
compact summary.
"""
from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from reil.data import machine
from reil.supervisors.cartpole import SPEC_RULE
from reil.tasks import get_task

CARTPOLE = get_task("cartpole")  # budget and success length have their one home there
SUCCESS_LEN = CARTPOLE.success_len
DEFAULT_ALGOS = ("reil", "reil-only-rl", "hg-dagger", "iarl")
SEED_GROUP = 1  # see Protocol.seed_group: each seed computed as it is alone, so a row is `reil train --seed S`
CHECKPOINT_DIR = "checkpoints"  # under --out: a task's state after its last chunk, a finished task's runs
LOCAL = "local"  # `--ray` without an address (Ray's own name for a new local instance)


def add_arguments(p) -> None:
    from reil.algorithms.config import DEFAULT_PROFILE, PROFILES

    p.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 per algorithm")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--algos", default=",".join(DEFAULT_ALGOS), help="comma-separated algorithm names")
    p.add_argument("--out", default="runs/bench/cartpole", help="output directory")
    p.add_argument("--budget", type=int, default=CARTPOLE.budget, help="environment steps before a run counts as failed")
    p.add_argument("--chunk", type=int, default=500, help="environment steps per compiled call (progress, early stop, "
                   "a checkpoint)")
    p.add_argument("--profile", default=DEFAULT_PROFILE, choices=tuple(PROFILES),
                   help=f"config fields set before --config and --set, which win (reil.algorithms.config.PROFILES): "
                        f"'{DEFAULT_PROFILE}' (default), the paper's equations; 'authors', every place where the "
                        "authors' CartPole code reads them otherwise (a diagnostic)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field for every algorithm")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="a JSON or YAML mapping of config fields for every algorithm (`reil config show`); --set wins")
    p.add_argument("--success-len", type=int, default=CARTPOLE.success_len,
                   help="consecutive agent steps that end a run (the paper's protocol: 3000; smaller only for smoke tests)")
    p.add_argument("--resume", action="store_true",
                   help="keep the algorithms already in --out/results.json that were run with the same seeds, "
                        "budget, profile and config, and continue the others from their checkpoints in "
                        f"--out/{CHECKPOINT_DIR} (written after every chunk; results.json after every algorithm), "
                        "so an interrupted run goes on from its last chunk as if it had not stopped")
    from reil.supervisors.cartpole import D_GOOD_SETS

    p.add_argument("--d-good", default=SPEC_RULE["d_good"], choices=tuple(D_GOOD_SETS),
                   help="the supervisor's acceptable set: the protocol's four-variable box (default) or the paper text's, which bounds only "
                        "|x| and |theta| (a diagnostic of the protocol)")
    p.add_argument("--handback", type=float, default=SPEC_RULE["handback"], metavar="SCALE",
                   help="the supervisor hands back once the state is inside D_good scaled by SCALE (default 1: "
                        "the paper's protocol, the first step inside; below 1: hysteresis, a diagnostic of the protocol)")
    p.add_argument("--expert", default=None, metavar="CHECKPOINT",
                   help="the supervisor's expert (default: the shipped one; another is a diagnostic of the "
                        "protocol, e.g. one made by `reil expert train cartpole --seed N --out CHECKPOINT`; on a "
                        "Ray cluster the same file must be at this path on every machine)")
    p.add_argument("--ray", nargs="?", const=LOCAL, default=None, metavar="ADDRESS",
                   help="run the tasks (an algorithm x --seeds-per-task seeds each) as Ray tasks, one core each: "
                        "without ADDRESS on a local Ray of --jobs workers (default: one per core), with ADDRESS on "
                        "the Ray cluster there (`ray start --head` on one machine, `ray start --address HOST:PORT` "
                        "on the others, then --ray HOST:PORT; docs/cluster.md). The results are those of one process")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="the size of the local Ray: N > 1 runs N tasks at once on a local Ray of N workers "
                        "(--ray's default: one per core); 1 (the default without --ray): one task after the "
                        "other in this process")
    p.add_argument("--seeds-per-task", type=int, default=None, metavar="K",
                   help="seeds vmapped together in one task (default: 1 on Ray with --seed-group 1, each seed its "
                        "own task; else all of an algorithm's seeds in one task, one compilation). With --seed-group "
                        "1 any K gives the same runs; with another group keep K when comparing")
    p.add_argument("--seed-group", type=int, default=SEED_GROUP, metavar="G",
                   help=f"seeds computed together; the groups of a batch run one after the other (default {SEED_GROUP}: "
                        "each seed as it is alone, so every run is `reil train cartpole --seed S` exactly; 0: the whole "
                        "batch at once). XLA rounds some float32 kernels differently for another batch size, so with "
                        "G > 1 runs can take another course than alone")
    p.add_argument("--no-progress", action="store_true")


def make_protocol(algo: str, budget: int, overrides: dict | None = None, shared_step: bool = True,
                  success_len: int = SUCCESS_LEN, d_good=None, expert=None, seed_group: int = SEED_GROUP):
    """`reil.protocols.cartpole.make_protocol` of the paper's `algo` with `overrides`."""
    from reil.algorithms.config import make_config
    from reil.protocols import cartpole as engine

    return engine.make_protocol(make_config(algo, "cartpole", **(overrides or {})), budget, success_len=success_len,
                                d_good=d_good, expert=expert, shared_step=shared_step, seed_group=seed_group)


def run_algo(algo: str, seeds, budget: int, *, chunk: int = 500, overrides: dict | None = None,
             shared_step: bool = True, success_len: int = SUCCESS_LEN, compact: bool = True, progress=None,
             keep_state: bool = False, d_good=None, expert=None, seed_group: int = SEED_GROUP,
             resume: bytes | None = None, on_checkpoint=None, checkpoint_key: dict | None = None) -> dict:
    """All `seeds` of `algo` side by side on the CartPole engine. Returns runs (one dict per
    seed), per-episode data, timings and, with `keep_state`, the final `RunState` and `StepLog`
    (of a run not resumed).

    `on_checkpoint(data, status)` runs after every chunk with the checkpoint of the batch
    (`bytes`: the batch's state and the episodes so far, `TaskBook`) and `status` (`steps`,
    `over`, `succeeded`, `n`); `resume=data` continues from such a checkpoint, with the same
    arguments, exactly where it was written; `checkpoint_key` goes into it as it is (what the
    caller compares before it resumes). `progress(algo, steps, runs over, n)` is the engine's
    (`run_seeds`)."""
    import jax

    from reil.protocols.cartpole import run_seeds

    seeds = [int(s) for s in seeds]
    p, expert_params = make_protocol(algo, budget, overrides, shared_step, success_len, d_good, expert, seed_group)
    book = TaskBook(p, seeds, chunk, checkpoint_key)
    start = None if resume is None else book.restore(resume)
    batch = list(book.batch)  # the seed positions of this call's batch
    t0 = time.perf_counter()

    def on_chunk(ch):
        book.chunk_done(ch, batch, time.perf_counter() - t0)
        if on_checkpoint is not None:
            on_checkpoint(book.checkpoint(ch, batch), book.status())

    res = run_seeds(p, expert_params, [seeds[b] for b in batch], chunk=chunk, compact=compact, progress=progress,
                    on_chunk=on_chunk, start=start, label=algo)
    final = book.final_carry()
    if not final["finite"].all():
        bad = [s for s, f in zip(seeds, final["finite"]) if not f]
        raise RuntimeError(f"{algo}: a loss became NaN/inf in seed(s) {bad}")
    if final["reset_overflow"].any():
        raise RuntimeError(f"{algo}: more episodes than precomputed reset states; raise default_reset_count")
    pre = p.config.pretrain_demo_steps  # demonstration steps count as environment and supervised steps
    runs = []
    for i, s in enumerate(seeds):
        e = book.c["episodes"][i]
        env_steps, sup, episodes = (int(final[k][i]) for k in ("env_steps", "supervised_steps", "episode"))
        # the per-step record and the carry are two views of the same run: they must agree
        assert pre + sum(e["lengths"]) == env_steps and pre + sum(e["supervised"]) == sup and not e["partial"]
        assert len(e["lengths"]) == episodes and e["success"] == bool(final["success"][i])
        runs.append({"algo": algo, "seed": s, "success": bool(final["success"][i]), "supervised_steps": sup,
                     "env_steps": env_steps, "episodes": episodes, "wall_time_s": round(book.c["finish_s"][i], 3),
                     "episode_lengths": e["lengths"], "episode_supervised_steps": e["supervised"],
                     **_events(e["events"])})
        if e.get("predictor") is not None:
            runs[-1]["predictor"] = e["predictor"]
    c = book.c
    out = {"algo": algo, "runs": runs, "setup_s": round(res["setup_s"], 3), "compile_s": round(res["compile_s"], 3),
           # an interrupted call's time up to its last checkpoint counts as run time
           "run_s": round(res["run_s"] + c["earlier_s"], 3), "steps_run": min(pre + c["chunks"] * chunk, budget),
           "seeds": len(seeds), "batch_sizes": sorted(set(res["batch_sizes"]) | set(c["batch_sizes"]), reverse=True),
           "config": p.config.to_dict(), "shared_step": shared_step, "resumed_at_chunk": book.resumed_at}
    if keep_state and resume is None:
        from reil.protocols.cartpole import own_steps

        run = res["state"]
        if shared_step and not pre:
            run = run._replace(learner=run.learner._replace(step=jax.numpy.asarray(own_steps(p, final["env_steps"]))))
        out["state"], out["log"] = run, res["log"]
    return out


class TaskBook:
    """The host side of one `run_algo` between chunks, and its checkpoint.

    `c` (JSON): chunks done; `batch`, the seed positions of the state's rows (the engine takes
    finished runs out of its batch, `run_seeds`' compaction); per seed its finished episodes
    (lengths, supervised steps), the unfinished episode's `f_demo` and whether an episode
    succeeded; each finished run's final carry and time; the time of earlier, interrupted calls.
    The checkpoint is that plus the batch's `RunState` (`pack_state`), written after every chunk,
    so a resumed call continues the batch from the chunk after it, with the rows of runs that
    were over by then kept in `c`."""

    def __init__(self, p, seeds: list[int], chunk: int, key: dict | None = None):
        from reil.metrics.episode import cartpole_success
        from reil.metrics.takeover import episode_counts

        self.p, self.seeds, self.chunk, self.success = p, seeds, chunk, cartpole_success
        self.episode_counts = episode_counts
        n = len(seeds)
        self.c = {"key": key, "chunks": 0, "batch": list(range(n)), "earlier_s": 0.0, "batch_sizes": [],
                  "episodes": [{"lengths": [], "supervised": [], "partial": [], "success": False, **self._events()}
                               for _ in range(n)],
                  "final": [None] * n, "finish_s": [None] * n}
        self.resumed_at = 0
        self.elapsed = 0.0

    def _events(self) -> dict:
        """A run's take-overs, asked take-overs and falls, and, with a critic, the take-over
        predictor's confusion counts (`reil.metrics.takeover`) with the current episode's values."""
        e = {"events": [], "partial_events": [0, 0]}  # per episode [take-overs, asked, fell]; the current one's
        if self.p.config.critic:
            e.update(predictor={}, partial_value=[])
        return e

    @property
    def batch(self) -> list[int]:
        return self.c["batch"]

    def restore(self, data: bytes):
        """`(chunks done, state)` of the checkpoint `data` for `run_seeds(start=...)`."""
        from reil.protocols.cartpole import init_runs

        import jax

        counters, leaves = unpack(data)
        c = {**json.loads(counters), "key": self.c["key"]}
        for e in c["episodes"]:  # a checkpoint from before these counts existed: unknown, not zero
            for k in self._events():
                e.setdefault(k, None)
        # the structure, shapes and dtypes of the batch's state, traced, not computed (no compilation)
        template = jax.eval_shape(lambda: init_runs(self.p, [self.seeds[b] for b in c["batch"]]))
        state = unpack_state(leaves, template)
        self.c, self.resumed_at = c, c["chunks"]
        return c["chunks"], state

    def chunk_done(self, ch, batch: list[int], elapsed: float) -> None:
        """Take in chunk `ch` of the call whose batch was `batch`: its episodes and finished runs."""
        c, p = self.c, self.p
        self.elapsed = elapsed
        log, positions = ch.log, [batch[j] for j in ch.positions]
        done = np.asarray(ch.run.env.done)
        for j, pos in enumerate(positions):
            e = c["episodes"][pos]
            counted = e["events"] is not None  # None: resumed from a checkpoint without them
            for t in np.flatnonzero(log.active[:, j]):
                f_t = int(log.f_demo[t, j])
                if counted:
                    e["partial_events"][0] += bool(f_t and e["partial"] and not e["partial"][-1])
                    e["partial_events"][1] += bool(log.asked[t, j])
                    if "predictor" in e:
                        e["partial_value"].append(float(log.value[t, j]))
                e["partial"].append(f_t)
                if log.last[t, j]:
                    f = np.asarray(e["partial"], np.int64)
                    if counted:
                        e["events"].append(e["partial_events"] + [int(log.terminated[t, j])])
                        e["partial_events"] = [0, 0]
                    if counted and "predictor" in e:
                        self.episode_counts(e["partial_value"], f, bool(log.terminated[t, j]), p.config.gamma,
                                       p.config.pretrain_demo_steps + sum(e["lengths"]), into=e["predictor"],
                                            r_step=p.config.r_task_min)
                        e["partial_value"] = []
                    e["lengths"].append(int(f.size))
                    e["supervised"].append(int(f.sum()))
                    e["success"] = e["success"] or bool(self.success(f, p.success_len, p.config.success_rule))
                    e["partial"] = []
            if done[j] and c["final"][pos] is None:  # over: its state stays frozen from here on
                c["final"][pos] = {k: np.asarray(v)[j].tolist() for k, v in ch.run.env._asdict().items()}
                c["finish_s"][pos] = c["earlier_s"] + elapsed
        c["chunks"] = ch.index + 1
        if len(positions) not in c["batch_sizes"]:
            c["batch_sizes"].append(len(positions))

    def checkpoint(self, ch, batch: list[int]) -> bytes:
        c = {**self.c, "batch": [batch[j] for j in ch.positions], "earlier_s": self.c["earlier_s"] + self.elapsed}
        return pack(json.dumps(c), ch.run)

    def status(self) -> dict:
        final = self.c["final"]
        return {"steps": min(self.p.config.pretrain_demo_steps + self.c["chunks"] * self.chunk, self.p.budget),
                "over": sum(f is not None for f in final), "succeeded": sum(bool(f and f["success"]) for f in final),
                "n": len(final)}

    def final_carry(self) -> dict:
        """Per seed (in `seeds` order), the carry of its last step."""
        final = self.c["final"]
        assert all(f is not None for f in final), "run_seeds returned before every run was over"
        return {k: np.asarray([f[k] for f in final]) for k in final[0] if np.ndim(final[0][k]) == 0}


def _events(events: list | None) -> dict:
    """A run's take-overs: forced (the state left D_good: the agent's mistakes) and asked
    (reil-ask), and its falls, in all and per episode (None: not recorded, a run resumed from a
    checkpoint written before they were)."""
    if events is None:
        return dict.fromkeys(("forced_takeovers", "asked_takeovers", "falls", "episode_forced_takeovers",
                              "episode_asked_takeovers", "episode_falls"))
    ev = np.asarray(events, np.int64).reshape(-1, 3)
    forced, asked, fell = ev[:, 0] - ev[:, 1], ev[:, 1], ev[:, 2]
    return {"forced_takeovers": int(forced.sum()), "asked_takeovers": int(asked.sum()), "falls": int(fell.sum()),
            "episode_forced_takeovers": forced.tolist(), "episode_asked_takeovers": asked.tolist(),
            "episode_falls": fell.tolist()}


def pack(counters: str, state) -> bytes:
    """A checkpoint: `counters` (JSON text) and the leaves of `state` as NumPy. The replay
    memories' unfilled rows are zeros: each leaf keeps its rows along axis 1 up to its last
    non-zero one (compared bit for bit, so -0.0 stays), which `unpack_state` pads back."""
    import flax.serialization
    import jax

    leaves = {}
    for i, x in enumerate(jax.tree.leaves(jax.device_get(state))):
        x = np.asarray(x)
        if x.ndim >= 2 and x.size:
            bits = x.view(f"u{x.itemsize}") if x.dtype != bool else x
            used = np.flatnonzero(np.any(bits != 0, axis=tuple(a for a in range(x.ndim) if a != 1)))
            x = x[:, :int(used[-1]) + 1 if used.size else 0]
        leaves[str(i)] = x
    return flax.serialization.msgpack_serialize({"counters": counters, "leaves": leaves})


def unpack(data: bytes) -> tuple[str, dict]:
    import flax.serialization

    payload = flax.serialization.msgpack_restore(data)
    return payload["counters"], payload["leaves"]


def unpack_state(leaves: dict, template):
    """The state of `pack`'s `leaves` in the structure, shapes and dtypes of `template`."""
    import jax
    import jax.numpy as jnp

    flat, tree = jax.tree.flatten(template)
    if len(leaves) != len(flat):
        raise ValueError(f"the checkpoint holds {len(leaves)} arrays, this engine's state {len(flat)}")
    out = []
    for i, t in enumerate(flat):
        x, shape = np.asarray(leaves[str(i)]), tuple(t.shape)
        if x.dtype != t.dtype or x.ndim != len(shape) or (x.shape[:1] + x.shape[2:] != shape[:1] + shape[2:]) \
                or (x.ndim >= 2 and x.shape[1] > shape[1]) or (x.ndim < 2 and x.shape != shape):
            raise ValueError(f"array {i} of the checkpoint is {x.dtype}{list(x.shape)}, the engine's "
                             f"{t.dtype}{list(shape)}")
        if x.shape != shape:
            full = np.zeros(shape, x.dtype)
            full[:, :x.shape[1]] = x
            x = full
        out.append(jnp.asarray(x))
    return jax.tree.unflatten(tree, out)


def run(args) -> dict:
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    if not algos:
        raise ValueError("--algos is empty")
    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    if args.ray not in (None, LOCAL) and args.jobs is not None:
        raise ValueError("--jobs sizes a local Ray; a cluster (--ray ADDRESS) has the size it was started with")
    if args.seeds_per_task is not None and args.seeds_per_task < 1:
        raise ValueError(f"--seeds-per-task must be >= 1, got {args.seeds_per_task}")
    on_ray = args.ray is not None or (args.jobs or 1) > 1
    if on_ray:  # before anything is written
        from reil.bench.parallel import import_ray

        import_ray()
    from reil.bench import report
    from reil.algorithms.config import PROFILES, typed_overrides
    from reil.errors import config_overrides
    from reil.supervisors.cartpole import expert_record, make_d_good

    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    # the profile's fields first, then --config, then --set: the later wins
    overrides = {**PROFILES[args.profile], **typed_overrides(config_overrides(args.config, args.set))}
    supervisor = {"d_good": args.d_good, "handback": float(args.handback)}
    d_good = make_d_good(**supervisor)
    expert = expert_record(args.expert)
    per_task = args.seeds_per_task or (1 if on_ray and args.seed_group == 1 else len(seeds))
    from reil.data.buffer import MEMORY_LIMIT_BYTES, row_bytes

    for a in algos:  # validate every name before the first long run
        p, _ = make_protocol(a, args.budget, overrides, success_len=args.success_len, d_good=d_good,
                             expert=args.expert, seed_group=args.seed_group)
        # a task's seeds hold their replay memories side by side (one vmapped state)
        need = min(per_task, len(seeds)) * p.config.buffer_capacity * row_bytes(4, 1)
        if need > MEMORY_LIMIT_BYTES:
            raise ValueError(f"{a}: {min(per_task, len(seeds))} seeds x buffer_capacity={p.config.buffer_capacity} is "
                             f"{need / 2**30:.1f} GiB of replay memory, over the limit of "
                             f"{MEMORY_LIMIT_BYTES / 2**30:.0f} GiB (reil.data.buffer.MEMORY_LIMIT_BYTES); "
                             "fewer --seeds-per-task")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    previous = report.read_results(out) if args.resume else None
    settings = {"seeds": seeds, "budget": args.budget, "success_len": args.success_len,
                "shared_step": True, "supervisor": supervisor, "expert": expert,
                "seed_group": args.seed_group, "profile": args.profile}  # seed groups round differently: --resume compares them too
    reused = _reusable(previous, algos, settings, overrides)
    kept = [r for r in (previous or {}).get("runs", []) if r["algo"] not in algos]  # finished work stays

    todo = [a for a in algos if a not in reused]
    tasks = [Task(a, tuple(seeds[i:i + per_task])) for a in todo for i in range(0, len(seeds), per_task)]
    # run_algo's arguments: the settings a resume compares, plus how to run them
    work = {**{k: settings[k] for k in ("budget", "success_len", "shared_step", "seed_group")},
            "chunk": args.chunk, "overrides": overrides, "d_good": d_good,
            # absolute: a Ray worker's working directory is not this one
            "expert": None if args.expert is None else str(Path(args.expert).resolve())}
    book = _Checkpoints(out / CHECKPOINT_DIR, settings, args.chunk, overrides)
    t0 = time.perf_counter()
    done, failed, files = dict(reused), {}, []
    finished, resumes = book.load(tasks) if args.resume else ({}, {})
    runner = {"workers": args.jobs or None, "address": None if args.ray in (None, LOCAL) else args.ray}

    def write():
        # after every algorithm: a crash or Ctrl-C later loses only the chunks since each task's checkpoint
        return _write(out, args, overrides, [done[a] for a in algos if a in done], kept, previous,
                      time.perf_counter() - t0, complete=len(done) == len(algos),
                      jobs=_jobs(on_ray, runner), per_task=per_task)

    def algo_over(a: str) -> None:
        mine = [t for t in tasks if t.algo == a]
        if any(t not in finished for t in mine):
            return
        done[a] = {**_merge(a, [finished[t] for t in mine]), **settings}
        nonlocal files
        files = write()
        book.remove(a)  # its runs are in results.json now

    with _progress(not args.no_progress, args.budget, tasks, finished) as progress:
        if not tasks or not todo:
            files = write()
        for a in dict.fromkeys(t.algo for t in finished):  # all its tasks were done before the stop
            algo_over(a)
        todo_tasks = [t for t in tasks if t not in finished]
        sink = book.sink(progress)
        for task, res in _execute(todo_tasks, work, resumes, book.key, sink, on_ray, runner):
            if isinstance(res, BaseException):
                # one task's failure (a NaN loss, say) does not cost the others their runs
                failed.setdefault(task.algo, []).append(res)
                progress.task_over(task, ok=False)
                print(f"reil bench cartpole: {task.name} failed: {type(res).__name__}: {res}", file=sys.stderr,
                      flush=True)
                continue
            finished[task] = res
            book.task_done(task, res)
            progress.task_over(task, ok=True, status=_status(res))
            algo_over(task.algo)
    if failed:
        first = next(e for errs in failed.values() for e in errs)
        raise RuntimeError(f"{', '.join(failed)} failed (the other algorithms' results are in {out}): "
                           + "; ".join(f"{a}: {errs[0]}" for a, errs in failed.items())) from first
    results = [done[a] for a in algos]
    runs = [r for res in results for r in res["runs"]]
    summary = report.summary(runs)
    return {"out": str(out), "wall_time_s": round(time.perf_counter() - t0, 3), "budget": args.budget,
            "seeds": len(seeds), "reused": sorted(reused),
            "algos": {a: {k: summary[a][k] for k in ("success", "n", "supervised_mean", "supervised_std",
                                                      "env_steps_mean")} for a in algos},
            # every run's own counts, successful or not: `--seeds 1 --first-seed S` prints those of
            # `reil train cartpole --seed S`
            "runs": [{k: r[k] for k in ("algo", "seed", "success", "supervised_steps", "env_steps", "episodes")}
                     for r in runs],
            "timing": {r["algo"]: {k: r[k] for k in ("compile_s", "run_s", "steps_run")} for r in results},
            "files": files}


class Task(NamedTuple):
    """One unit of work: `seeds` of `algo`, vmapped together in one `run_algo` call."""

    algo: str
    seeds: tuple[int, ...]

    @property
    def name(self) -> str:  # the seeds of a task are consecutive
        return f"{self.algo}-s{self.seeds[0]}-{self.seeds[-1]}"


def _jobs(on_ray: bool, runner: dict) -> int:
    """How many tasks could run at once (results.json's `jobs`)."""
    if not on_ray:
        return 1
    if runner["address"] is None:
        from reil.bench.parallel import local_workers

        return runner["workers"] or local_workers()
    import ray

    return int(ray.cluster_resources().get("CPU", 0)) if ray.is_initialized() else 0


def _execute(tasks: list[Task], work: dict, resumes: dict, key, sink, on_ray: bool, runner: dict):
    """Yield `(task, result or exception)` for every task as it finishes: one after the other in
    this process, or as Ray tasks (`reil.bench.parallel.run_tasks`). A task sends its
    checkpoints and progress through `sink(task_name, data, status)`: called here, or, from a Ray
    task, delivered here through Ray."""
    if not on_ray:
        for t in tasks:
            try:
                yield t, _run_task((t, work, resumes.get(t), key(t)), sink)
            except Exception as e:  # noqa: BLE001 - reported, and raised once the others have run
                yield t, e
        return
    from reil.bench.parallel import run_tasks

    # in --algos order, so list the slowest first: a long task started last holds up the end
    items = [(t, work, resumes.get(t), key(t)) for t in tasks]
    for (t, *_), res in run_tasks(_run_task, items, address=runner["address"], workers=runner["workers"],
                                    on_message=sink):
        yield t, res


def _run_task(item, report) -> dict:
    """One task: `run_algo` on its seeds, from its checkpoint where it has one; every chunk's
    checkpoint goes to `report(name, data, status)`. In this process or in a Ray worker."""
    task, work, resume, key = item
    if work["expert"] is not None:  # on a cluster: the file at that path on this machine
        from reil.supervisors.cartpole import expert_record

        if expert_record(work["expert"])["sha256"] != key["expert"]["sha256"]:
            raise ValueError(f"the expert {work['expert']} on {platform.node()} is not the one at that path where "
                             "the table was started")
    t = time.perf_counter()
    res = run_algo(task.algo, task.seeds, resume=resume, checkpoint_key=key,
                   on_checkpoint=lambda data, status: report(task.name, data, status), **work)
    return {**res, "wall_s": round(time.perf_counter() - t, 3)}


def _status(res: dict) -> dict:
    runs = res["runs"]
    return {"steps": res["steps_run"], "over": len(runs), "succeeded": sum(r["success"] for r in runs), "n": len(runs)}


def _merge(algo: str, parts: list[dict]) -> dict:
    """An algorithm's result from those of its tasks (in seed order): their runs, their times
    added up (the core time; they may have run side by side)."""
    first = parts[0]
    return {"algo": algo, "runs": [r for p in parts for r in p["runs"]],
            **{k: round(sum(p[k] for p in parts), 3) for k in ("setup_s", "compile_s", "run_s", "wall_s")},
            "steps_run": max(p["steps_run"] for p in parts), "seeds": sum(p["seeds"] for p in parts),
            "batch_sizes": sorted({b for p in parts for b in p["batch_sizes"]}, reverse=True),
            "config": first["config"], "shared_step": first["shared_step"], "tasks": len(parts)}


class _Checkpoints:
    """`--out/checkpoints`: per task `TASK.msgpack`, the checkpoint of its last chunk, and, once
    it is over, `TASK.json`, its result; each holds the task's settings (`key`), which a resume
    compares with its own. Written here, whichever process or machine ran the chunk."""

    def __init__(self, path: Path, settings: dict, chunk: int, overrides: dict):
        self.path, self.settings, self.chunk, self.overrides = path, settings, chunk, overrides

    def key(self, task: Task) -> dict:
        from reil.algorithms.config import make_config

        return json.loads(json.dumps({**self.settings, "seeds": list(task.seeds), "chunk": self.chunk,
                                      "config": make_config(task.algo, "cartpole", **self.overrides).to_dict()}))

    def _differ(self, theirs: dict, task: Task) -> list[str]:
        from reil.supervisors.cartpole import same_expert

        from reil.algorithms.config import ReILConfig

        mine = self.key(task)
        if isinstance(theirs.get("config"), dict):
            # a checkpoint written before a config field existed ran with that field's default
            theirs = {**theirs, "config": json.loads(json.dumps(ReILConfig.from_dict(theirs["config"]).to_dict()))}
        return [k for k in mine if not (same_expert if k == "expert" else lambda a, b: a == b)(theirs.get(k), mine[k])]

    def sink(self, progress):
        from reil.data.atomic import atomic_write, make_dir

        def on_message(name: str, data: bytes, status: dict) -> None:
            make_dir(self.path)
            atomic_write(self.path / f"{name}.msgpack", data)
            progress.chunk(name, status)

        return on_message

    def task_done(self, task: Task, res: dict) -> None:
        from reil.data.atomic import atomic_write, make_dir

        make_dir(self.path)
        result = {k: v for k, v in res.items() if k not in ("state", "log")}
        atomic_write(self.path / f"{task.name}.json", json.dumps({"key": self.key(task), "result": result}).encode())
        (self.path / f"{task.name}.msgpack").unlink(missing_ok=True)

    def load(self, tasks: list[Task]) -> tuple[dict, dict]:
        """The finished tasks' results and the others' checkpoints (`bytes`) that this invocation
        can continue from; a file made with other settings is said on stderr and not used."""
        finished, resumes = {}, {}
        for t in tasks:
            done, part = self.path / f"{t.name}.json", self.path / f"{t.name}.msgpack"
            try:
                if done.exists():
                    saved = json.loads(done.read_text())
                    differ = self._differ(saved["key"], t)
                    if not differ:
                        finished[t] = saved["result"]
                        print(f"reil bench cartpole: --resume keeps the finished task {t.name}", file=sys.stderr)
                        continue
                    print(f"reil bench cartpole: --resume runs {t.name} again: {', '.join(differ)} differ from "
                          f"{done}", file=sys.stderr)
                if part.exists():
                    data = part.read_bytes()
                    counters, _ = unpack(data)
                    saved = json.loads(counters)
                    differ = self._differ(saved.get("key", {}), t)
                    if differ:
                        print(f"reil bench cartpole: --resume starts {t.name} over: {', '.join(differ)} differ from "
                              f"its checkpoint {part}", file=sys.stderr)
                        continue
                    resumes[t] = data
                    print(f"reil bench cartpole: --resume continues {t.name} after its chunk {saved['chunks']}",
                          file=sys.stderr)
            except (OSError, ValueError, KeyError, TypeError) as e:  # a damaged file: the task starts over
                print(f"reil bench cartpole: --resume starts {t.name} over: its checkpoint does not load "
                      f"({type(e).__name__}: {e})", file=sys.stderr)
        return finished, resumes

    def remove(self, algo: str) -> None:
        """Every checkpoint of `algo`, whatever seeds its tasks had."""
        import re

        pattern = re.compile(rf"{re.escape(algo)}-s\d+-\d+\.(msgpack|json)(\.tmp)?")
        for f in self.path.glob("*") if self.path.is_dir() else []:
            if pattern.fullmatch(f.name):
                f.unlink(missing_ok=True)
        if self.path.is_dir() and not any(self.path.iterdir()):
            self.path.rmdir()


PER_ALGO_KEYS = ("setup_s", "compile_s", "run_s", "steps_run", "batch_sizes", "config", "tasks",
                 "seeds", "budget", "success_len", "shared_step", "supervisor", "expert", "seed_group", "profile",
                 "wall_s", "command")


def setting_default(key: str):
    """What a results file written before a setting existed was run with: SPEC 3's rule, the
    first shipped expert, the whole batch at once and the paper's profile (its `--authors-code`
    runs show in their config, which a resume compares too)."""
    from reil.algorithms.config import DEFAULT_PROFILE
    from reil.supervisors.cartpole import FIRST_EXPERT

    return {"supervisor": SPEC_RULE, "expert": FIRST_EXPERT, "seed_group": 0, "profile": DEFAULT_PROFILE}.get(key)


def _write(out: Path, args, overrides: dict, results: list[dict], kept: list[dict], previous: dict | None,
           wall: float, complete: bool, jobs: int, per_task: int) -> list[str]:
    from reil.bench import report

    command = "reil bench cartpole " + " ".join(sys.argv[3:] if sys.argv[1:3] == ["bench", "cartpole"] else sys.argv[1:])
    per_algo = {r["algo"]: {"command": command, **{k: r[k] for k in PER_ALGO_KEYS if k in r}} for r in results}
    kept_algos = list(dict.fromkeys(r["algo"] for r in kept))
    per_algo.update({a: previous["meta"]["per_algo"][a] for a in kept_algos if a in previous["meta"]["per_algo"]})
    # the time the whole table took: this invocation plus what it reused or kept
    earlier_s = (sum(r["wall_s"] for r in results if r.get("reused"))
                 + sum(per_algo[a].get("wall_s", _wall(per_algo[a])) for a in kept_algos if a in per_algo))
    meta = {"command": command, "argv": sys.argv, "machine": machine.describe(),
            "wall_time_s": round(wall + earlier_s, 3),
            "this_invocation_wall_time_s": round(wall, 3), "complete": complete, "budget": args.budget,
            "seeds": results[0]["seeds"] if results else args.seeds, "algos": [r["algo"] for r in results],
            "reused": [r["algo"] for r in results if r.get("reused")], "kept_from_previous": kept_algos,
            "profile": args.profile, "overrides": overrides, "chunk": args.chunk, "shared_step": True,
            "success_len": args.success_len, "supervisor": results[0]["supervisor"] if results else None,
            "expert": results[0]["expert"] if results else None,
            # how many tasks could run at once (Ray workers), and how many seeds a task had
            "jobs": jobs, "ray": args.ray, "seeds_per_task": per_task, "seed_group": args.seed_group,
            # with --jobs > 1 the tasks overlap: their own times add up to more than the wall time
            "core_time_s": round(sum(per_algo[a].get("wall_s", _wall(per_algo[a])) for a in per_algo), 3),
            "per_algo": per_algo}
    return report.write_all(out, [r for res in results for r in res["runs"]] + kept, meta)


def _wall(per_algo: dict) -> float:
    """Wall time of one algorithm in a file written before `wall_s` was recorded."""
    return round(sum(per_algo.get(k, 0.0) for k in ("setup_s", "compile_s", "run_s")), 3)


def _reusable(previous: dict | None, algos, settings: dict, overrides: dict) -> dict:
    """The algorithms of `previous` that `--resume` keeps: run with the same seeds, budget,
    success length, update-counter mode, profile and resolved config as this invocation would use."""
    if previous is None:
        return {}
    from reil.algorithms.config import ReILConfig, make_config
    from reil.bench.report import RESULTS_FILE
    from reil.supervisors.cartpole import same_expert

    meta, out = previous["meta"], {}
    for a in algos:
        pa, runs = meta["per_algo"].get(a), [r for r in previous["runs"] if r["algo"] == a]
        if pa is None or not runs:
            continue
        mine = json.loads(json.dumps({**settings, "config": make_config(a, "cartpole", **overrides).to_dict()}))
        # a config written before a field existed ran with that field's default
        config = pa.get("config")
        theirs = {**{k: pa.get(k, meta.get(k, setting_default(k))) for k in settings},
                  "config": None if config is None else ReILConfig.from_dict(config).to_dict()}
        same = {"expert": same_expert}
        differ = [k for k in mine if not same.get(k, lambda a, b: a == b)(theirs[k], mine[k])]
        if differ:
            print(f"reil bench cartpole: --resume runs {a} again: {', '.join(differ)} differ from the {RESULTS_FILE} in "
                  f"--out", file=sys.stderr)
            continue
        print(f"reil bench cartpole: --resume keeps {a} ({len(runs)} runs) from the {RESULTS_FILE} in --out",
              file=sys.stderr)
        out[a] = {**{k: pa[k] for k in PER_ALGO_KEYS if k in pa}, **theirs, "algo": a, "runs": runs, "reused": True,
                  "wall_s": pa.get("wall_s", _wall(pa)), "command": pa.get("command", meta.get("command"))}
    return out


class _progress:
    """Progress of the tasks, per algorithm: a rich bar over its seeds' steps on a terminal (a
    run that is over counts its whole budget), with its tasks done and runs succeeded; in a log
    file (stderr not a terminal, e.g. `nohup` or CI) a plain line per task (they may run side
    by side) at most every `LOG_EVERY_S` seconds and when it is over; nothing when disabled."""

    LOG_EVERY_S = 30.0

    def __init__(self, enabled: bool, budget: int, tasks: list, finished: dict):
        self.enabled, self.budget = enabled, budget
        self.tasks = {t.name: t for t in tasks}
        self.status = {t.name: {"steps": 0, "over": 0, "succeeded": 0, "n": len(t.seeds)} for t in tasks}
        self.over: dict = {}  # task name -> ok
        for t, res in finished.items():
            self.status[t.name], self.over[t.name] = _status(res), True
        self.p, self.log = None, False
        self.bars: dict = {}

    def __enter__(self):
        if not self.enabled:
            return self
        console = _stderr_console()
        if not console.is_terminal:
            self.log, self.t0, self.last = True, time.perf_counter(), {}
            return self
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.p = Progress(TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(), console=console)
        self.p.start()
        for a in dict.fromkeys(t.algo for t in self.tasks.values()):
            self.bars[a] = self.p.add_task(a, total=self.budget * sum(len(t.seeds) for t in self.tasks.values()
                                                                      if t.algo == a))
            self._draw(a)
        return self

    def chunk(self, name: str, status: dict) -> None:
        if name in self.over:  # a finished task's last messages may come after its result
            return
        self.status[name] = status
        self._show(name)

    def task_over(self, task, ok: bool, status: dict | None = None) -> None:
        if status is not None:
            self.status[task.name] = status
        self.over[task.name] = ok
        self._show(task.name)

    def _show(self, name: str) -> None:
        if self.p is not None:
            self._draw(self.tasks[name].algo)
        elif self.log:
            now = time.perf_counter() - self.t0
            if name in self.over or now - self.last.get(name, -self.LOG_EVERY_S) >= self.LOG_EVERY_S:
                self.last[name] = now
                s = self.status[name]
                end = "" if name not in self.over else (", task done" if self.over[name] else ", task failed")
                print(f"[{now:7.0f} s] {name}: step {s['steps']}/{self.budget} of the budget, {s['over']}/{s['n']} "
                      f"runs over, {s['succeeded']} succeeded{end}", file=sys.stderr, flush=True)

    def _draw(self, algo: str) -> None:
        mine = [n for n, t in self.tasks.items() if t.algo == algo]
        st = [self.status[n] for n in mine]
        seed_steps = sum(s["over"] * self.budget + (s["n"] - s["over"]) * s["steps"] for s in st)
        ok, failed = sum(self.over.get(n) is True for n in mine), sum(self.over.get(n) is False for n in mine)
        self.p.update(self.bars[algo], completed=seed_steps,
                      description=f"{algo:<14} tasks done {ok}/{len(mine)}{f', {failed} failed' if failed else ''}, runs over "
                                  f"{sum(s['over'] for s in st)}/{sum(s['n'] for s in st)}, "
                                  f"succeeded {sum(s['succeeded'] for s in st)}")

    def __exit__(self, *exc):
        if self.p is not None:
            self.p.stop()
        return False


def _stderr_console():
    from rich.console import Console

    return Console(stderr=True)
