"""CartPole table of the paper (SPEC 3): every algorithm x seed, seeds vectorised in one process.

`reil bench cartpole [--seeds 20] [--algos reil,reil-only-rl,hg-dagger,iarl] [--out DIR]
[--budget 50000] [--jobs N]` runs the online protocol of `reil train cartpole` for all seeds of an
algorithm at once (`reil.bench.vector`: `vmap` over seeds, `lax.scan` over environment steps and
over the U/S updates), in chunks of `--chunk` steps, until every run has succeeded or used its
budget. With `--jobs N` up to N algorithms run side by side, each in a worker process pinned to
its own core (`reil.bench.parallel`).
It writes `results.json`, `table.md` and `supervised_vs_performance.png` to `--out`
(`reil.bench.report`) and prints a compact summary.
"""
from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

from reil.supervisors.cartpole import SPEC_RULE
from reil.tasks import get_task

CARTPOLE = get_task("cartpole")  # budget and success length have their one home there
SUCCESS_LEN = CARTPOLE.success_len
DEFAULT_ALGOS = ("reil", "reil-only-rl", "hg-dagger", "iarl")
SEED_GROUP = 0  # see Protocol.seed_group


def add_arguments(p) -> None:
    p.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 per algorithm")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--algos", default=",".join(DEFAULT_ALGOS), help="comma-separated SPEC 2 names")
    p.add_argument("--out", default="docs/results/cartpole", help="output directory")
    p.add_argument("--budget", type=int, default=CARTPOLE.budget, help="environment steps before a run counts as failed")
    p.add_argument("--chunk", type=int, default=500, help="environment steps per compiled call (progress, early stop)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field for every algorithm")
    p.add_argument("--per-seed-step", action="store_true",
                   help="batch the learner's update counter per seed (slower; for measurement)")
    p.add_argument("--success-len", type=int, default=CARTPOLE.success_len,
                   help="consecutive agent steps that end a run (SPEC 3: 3000; smaller only for smoke tests)")
    p.add_argument("--no-compact", action="store_true",
                   help="keep finished runs in the batch to the end (default: shrink the batch as runs finish)")
    p.add_argument("--resume", action="store_true",
                   help="keep the algorithms already in --out/results.json that were run with the same seeds, "
                        "budget and config, and run only the others (the files are written after every algorithm)")
    from reil.supervisors.cartpole import D_GOOD_SETS

    p.add_argument("--d-good", default=SPEC_RULE["d_good"], choices=tuple(D_GOOD_SETS),
                   help="the supervisor's acceptable set: SPEC 3's (default) or the paper text's, which bounds only "
                        "|x| and |theta| (a diagnostic of the protocol)")
    p.add_argument("--handback", type=float, default=SPEC_RULE["handback"], metavar="SCALE",
                   help="the supervisor hands back once the state is inside D_good scaled by SCALE (default 1: "
                        "SPEC 3, the first step inside; below 1: hysteresis, a diagnostic of the protocol)")
    p.add_argument("--expert", default=None, metavar="CHECKPOINT",
                   help="the supervisor's expert (default: the shipped one; another is a diagnostic of the "
                        "protocol, e.g. one made by `reil expert train cartpole --seed N --out CHECKPOINT`)")
    p.add_argument("--authors-code", action="store_true",
                   help="learn as the authors' CartPole code does where it reads the paper otherwise: uniform-mixture "
                        "exploration and target noise, twin critics from one init, a BC step every update "
                        "(AUTHORS_CODE in reil/algorithms/config.py; a diagnostic, --set overrides it)")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="run up to N algorithms at once, each in its own process pinned to one core (default 1: "
                        "one after the other in this process); an algorithm's seeds always share one process, so "
                        "the results are those of --jobs 1")
    p.add_argument("--seed-group", type=int, default=SEED_GROUP, metavar="G",
                   help=f"seeds computed together; the groups of a batch run one after the other (default {SEED_GROUP}: "
                        "the whole batch at once). Cache blocking, faster (2: about 16%% per update at 20 seeds), but "
                        "XLA rounds some kernels differently for another batch size, so runs can differ from G=0's")
    p.add_argument("--no-progress", action="store_true")


def make_protocol(algo: str, budget: int, overrides: dict | None = None, shared_step: bool = True,
                  success_len: int = SUCCESS_LEN, d_good=None, expert=None, seed_group: int = SEED_GROUP):
    from reil.algorithms.config import make_config
    from reil.algorithms.reil import Learner
    from reil.bench.vector import ExpertSpec, Protocol
    from reil.models.policy import load_policy
    from reil.supervisors.cartpole import SPEC_D_GOOD, expert_path

    config = make_config(algo, "cartpole", **(overrides or {}))
    if config.pretrain_demo_steps or config.pretrain_updates:
        raise ValueError(f"{algo}: BC pre-training is not part of the vectorised benchmark; use `reil train`")
    if config.epochs_per_episode:
        raise ValueError(f"{algo}: updates between episodes (epochs_per_episode) are not part of this benchmark")
    if budget < 1:
        raise ValueError(f"budget must be >= 1 environment step, got {budget}")
    params, meta, _ = load_policy(expert if expert is not None else expert_path())
    learner = Learner(config, obs_dim=4, act_dim=1, low=(-1.0,), high=(1.0,))
    if success_len < 1:
        raise ValueError(f"success_len must be >= 1, got {success_len}")
    if seed_group < 0:
        raise ValueError(f"seed_group must be >= 0, got {seed_group}")
    return Protocol(learner, ExpertSpec.from_meta(meta), budget, success_len=success_len,
                    d_good=SPEC_D_GOOD if d_good is None else d_good, shared_step=shared_step,
                    seed_group=seed_group), params


def run_algo(algo: str, seeds, budget: int, *, chunk: int = 500, overrides: dict | None = None,
             shared_step: bool = True, success_len: int = SUCCESS_LEN, compact: bool = True, progress=None,
             keep_state: bool = False, d_good=None, expert=None, seed_group: int = SEED_GROUP) -> dict:
    """All `seeds` of `algo` side by side. Returns runs (one dict per seed), per-episode data,
    timings and, with `keep_state`, the final `RunState` and the per-step `StepLog`."""
    from reil.bench.vector import (StepLog, default_reset_count, episodes_from_logs, init_runs, noise_tables, own_steps,
                                   reset_table, run_chunk)
    from reil.metrics.episode import cartpole_success

    seeds = [int(s) for s in seeds]
    p, expert_params = make_protocol(algo, budget, overrides, shared_step, success_len, d_good, expert, seed_group)
    chunk = max(1, min(chunk, budget))
    n_chunks = -(-budget // chunk)
    t0 = time.perf_counter()
    noise = noise_tables(p, seeds, n_chunks * chunk)
    resets = jax.numpy.asarray(reset_table(seeds, default_reset_count(budget)))
    base_keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in seeds])
    expert_params = jax.tree.map(jax.numpy.asarray, expert_params)
    run = init_runs(p, seeds)
    t_setup = time.perf_counter() - t0

    # `idx`: the original seed positions in the current batch. Between chunks, once at most half
    # the batch is still running, the batch shrinks to the next power of two that holds the live
    # runs (finished runs leave with their frozen state): per-seed cost is compute-bound, so a
    # straggler no longer pays for the finished ones. One compile per batch size.
    idx = np.arange(len(seeds))
    compiled, t_compile = {}, 0.0
    left: dict = {}  # seed position -> final RunState (NumPy) of runs taken out of the batch

    def args(i):
        g0 = i * chunk
        return (jax.numpy.arange(g0, g0 + chunk, dtype=jax.numpy.int32),
                jax.numpy.asarray(noise[g0:g0 + chunk][:, idx]), resets[idx], base_keys[idx], expert_params)

    chunk_logs, finish_time = [], np.full(len(seeds), np.nan)
    t0 = time.perf_counter()
    for i in range(n_chunks):
        if len(idx) not in compiled:
            tc = time.perf_counter()
            compiled[len(idx)] = run_chunk.lower(p, run, *args(i)).compile()
            t_compile += time.perf_counter() - tc
        run, log = compiled[len(idx)](run, *args(i))
        chunk_logs.append((idx, jax.tree.map(np.asarray, log)))
        done = np.asarray(run.env.done)
        now = time.perf_counter() - t0 - t_compile
        finish_time[idx[np.isnan(finish_time[idx]) & done]] = now
        if progress is not None:
            progress(algo, min((i + 1) * chunk, budget), int(np.sum(~np.isnan(finish_time))), len(seeds))
        if done.all():
            break
        target = 1 << int(np.ceil(np.log2((~done).sum())))
        if compact and target < len(idx):
            keep = np.concatenate([np.flatnonzero(~done), np.flatnonzero(done)[:target - int((~done).sum())]])
            for j in np.setdiff1d(np.arange(len(idx)), keep):
                left[int(idx[j])] = _row(run, j)
            run = _take(run, keep)
            idx = idx[keep]
    for j, k in enumerate(idx):
        left[int(k)] = _row(run, j)
    run = jax.tree.map(lambda *xs: np.stack(xs), *[left[k] for k in range(len(seeds))])
    t_run = time.perf_counter() - t0 - t_compile
    env = jax.tree.map(np.asarray, run.env)
    if env.reset_overflow.any():
        raise RuntimeError(f"{algo}: more episodes than precomputed reset states; raise default_reset_count")
    if not env.finite.all():
        bad = [s for s, f in zip(seeds, env.finite) if not f]
        raise RuntimeError(f"{algo}: a loss became NaN/inf in seed(s) {bad}")
    n_steps = sum(lg.active.shape[0] for _, lg in chunk_logs)
    log = StepLog(np.zeros((n_steps, len(seeds)), bool), np.zeros((n_steps, len(seeds)), np.int8),
                  np.zeros((n_steps, len(seeds)), bool))
    row = 0
    for ix, lg in chunk_logs:
        for full, part in zip(log, lg):
            full[row:row + part.shape[0], ix] = part
        row += lg.active.shape[0]
    eps = episodes_from_logs(log)
    runs = []
    for i, s in enumerate(seeds):
        e = eps[i]
        # the per-step record and the carry are two views of the same run: they must agree
        assert sum(e["lengths"]) == int(env.env_steps[i]) and sum(e["supervised"]) == int(env.supervised_steps[i])
        assert len(e["lengths"]) == int(env.episode[i])
        assert any(cartpole_success(f, p.success_len) for f in e["f_demo"]) == bool(env.success[i])
        runs.append({"algo": algo, "seed": s, "success": bool(env.success[i]),
                     "supervised_steps": int(env.supervised_steps[i]), "env_steps": int(env.env_steps[i]),
                     "episodes": int(env.episode[i]), "wall_time_s": round(float(finish_time[i]), 3),
                     "episode_lengths": e["lengths"], "episode_supervised_steps": e["supervised"]})
    out = {"algo": algo, "runs": runs, "setup_s": round(t_setup, 3), "compile_s": round(t_compile, 3),
           "run_s": round(t_run, 3), "steps_run": int(min(len(chunk_logs) * chunk, budget)), "seeds": len(seeds),
           "batch_sizes": sorted(compiled, reverse=True),
           "config": p.config.to_dict(), "shared_step": shared_step}
    if keep_state:
        if shared_step:
            run = run._replace(learner=run.learner._replace(step=jax.numpy.asarray(own_steps(p, env.env_steps))))
        out["state"], out["log"] = run, log
    return out


def _row(run, j):
    """One run's state as NumPy (a shared scalar `learner.step` is copied as it is)."""
    return jax.tree.map(lambda x: np.asarray(x)[j] if np.ndim(x) > 0 else np.asarray(x), run)


def _take(run, keep):
    """Rows `keep` of every per-seed array (a shared scalar `learner.step` stays as it is)."""
    sel = jax.numpy.asarray(keep)
    return jax.tree.map(lambda x: x[sel] if x.ndim > 0 else x, run)


def _machine() -> dict:
    return {"platform": platform.platform(), "python": platform.python_version(), "processor": platform.processor(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__, "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()]}


def run(args) -> dict:
    from reil.bench import report
    from reil.cli.common import parse_overrides
    from reil.supervisors.cartpole import expert_record, make_d_good

    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    if not algos:
        raise ValueError("--algos is empty")
    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    overrides = parse_overrides(args.set)
    if args.authors_code:
        from reil.algorithms.config import AUTHORS_CODE

        overrides = {**AUTHORS_CODE, **overrides}
    supervisor = {"d_good": args.d_good, "handback": float(args.handback)}
    d_good = make_d_good(**supervisor)
    expert = expert_record(args.expert)
    for a in algos:  # validate every name before the first long run
        make_protocol(a, args.budget, overrides, success_len=args.success_len, d_good=d_good, expert=args.expert,
                      seed_group=args.seed_group)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    previous = report.read_results(out) if args.resume else None
    settings = {"seeds": seeds, "budget": args.budget, "success_len": args.success_len,
                "shared_step": not args.per_seed_step, "supervisor": supervisor, "expert": expert,
                "seed_group": args.seed_group}  # seed groups round differently: --resume compares them too
    reused = _reusable(previous, algos, settings, overrides)
    kept = [r for r in (previous or {}).get("runs", []) if r["algo"] not in algos]  # finished work stays

    todo = [a for a in algos if a not in reused]
    # run_algo's arguments: the settings a resume compares, plus how to run them
    work = {**{k: settings[k] for k in ("seeds", "budget", "success_len", "shared_step", "seed_group")},
            "chunk": args.chunk, "overrides": overrides, "compact": not args.no_compact, "d_good": d_good,
            "expert": args.expert}
    t0 = time.perf_counter()
    done, failed, files = dict(reused), {}, []

    def write():
        # after every algorithm: a crash or Ctrl-C later loses only the algorithms then running
        return _write(out, args, overrides, [done[a] for a in algos if a in done], kept, previous,
                      time.perf_counter() - t0, complete=len(done) == len(algos))

    with _progress(not args.no_progress, args.budget, todo) as progress:
        if not todo:
            files = write()
        for a, res in _run_algos(todo, work, args.jobs, progress):
            if isinstance(res, BaseException):
                # one algorithm's failure (a NaN loss, say) does not cost the others their runs
                failed[a] = res
                print(f"reil bench cartpole: {a} failed: {type(res).__name__}: {res}", file=sys.stderr, flush=True)
                continue
            done[a] = {**res, **settings}
            files = write()
    if failed:
        raise RuntimeError(f"{', '.join(failed)} failed (the other algorithms' results are in {out}): "
                           + "; ".join(f"{a}: {e}" for a, e in failed.items())) from next(iter(failed.values()))
    results = [done[a] for a in algos]
    runs = [r for res in results for r in res["runs"]]
    summary = report.summary(runs)
    return {"out": str(out), "wall_time_s": round(time.perf_counter() - t0, 3), "budget": args.budget,
            "seeds": len(seeds), "reused": sorted(reused),
            "algos": {a: {k: summary[a][k] for k in ("success", "n", "supervised_mean", "supervised_std",
                                                      "env_steps_mean")} for a in algos},
            "timing": {r["algo"]: {k: r[k] for k in ("compile_s", "run_s", "steps_run")} for r in results},
            "files": files}


# Single-core seconds of each algorithm's 20 seeds in the committed table (docs/results/cartpole):
# with --jobs the longest start first, so that the last to finish is not a long one started late.
RELATIVE_COST = {"reil-only-rl": 5916, "iarl": 3983, "reil": 2397, "hg-dagger": 723}


def _run_algos(todo: list[str], work: dict, jobs: int, progress):
    """Yield `(algo, result or exception)` for every algorithm of `todo` as it finishes: one after
    the other in this process (`jobs == 1`), or up to `jobs` at once in pinned worker processes."""
    if jobs == 1:
        for a in todo:
            try:
                yield a, _timed_run(a, work, progress)
            except Exception as e:  # noqa: BLE001 - reported, and raised once the others have run
                yield a, e
        return
    from reil.bench.parallel import run_pinned

    order = sorted(todo, key=lambda a: -RELATIVE_COST.get(a, 0))
    for (a, _), res in run_pinned(_worker, [(a, work) for a in order], jobs, progress):
        yield a, res


def _worker(item, report):
    return _timed_run(*item, report)


def _timed_run(algo: str, work: dict, progress) -> dict:
    t = time.perf_counter()
    res = run_algo(algo, progress=progress, **work)
    return {**res, "wall_s": round(time.perf_counter() - t, 3)}


PER_ALGO_KEYS = ("setup_s", "compile_s", "run_s", "steps_run", "batch_sizes", "config",
                 "seeds", "budget", "success_len", "shared_step", "supervisor", "expert", "seed_group", "wall_s",
                 "command")


def setting_default(key: str):
    """What a results file written before a setting existed was run with: SPEC 3's rule, the
    first shipped expert and the whole batch at once."""
    from reil.supervisors.cartpole import FIRST_EXPERT

    return {"supervisor": SPEC_RULE, "expert": FIRST_EXPERT, "seed_group": 0}.get(key)


def _write(out: Path, args, overrides: dict, results: list[dict], kept: list[dict], previous: dict | None,
           wall: float, complete: bool) -> list[str]:
    from reil.bench import report

    command = "reil bench cartpole " + " ".join(sys.argv[3:] if sys.argv[1:3] == ["bench", "cartpole"] else sys.argv[1:])
    per_algo = {r["algo"]: {"command": command, **{k: r[k] for k in PER_ALGO_KEYS if k in r}} for r in results}
    kept_algos = list(dict.fromkeys(r["algo"] for r in kept))
    per_algo.update({a: previous["meta"]["per_algo"][a] for a in kept_algos if a in previous["meta"]["per_algo"]})
    # the time the whole table took: this invocation plus what it reused or kept
    earlier_s = (sum(r["wall_s"] for r in results if r.get("reused"))
                 + sum(per_algo[a].get("wall_s", _wall(per_algo[a])) for a in kept_algos if a in per_algo))
    meta = {"command": command, "argv": sys.argv, "machine": _machine(),
            "wall_time_s": round(wall + earlier_s, 3),
            "this_invocation_wall_time_s": round(wall, 3), "complete": complete, "budget": args.budget,
            "seeds": results[0]["seeds"], "algos": [r["algo"] for r in results],
            "reused": [r["algo"] for r in results if r.get("reused")], "kept_from_previous": kept_algos,
            "overrides": overrides, "chunk": args.chunk, "shared_step": not args.per_seed_step,
            "success_len": args.success_len, "supervisor": results[0]["supervisor"], "expert": results[0]["expert"],
            "compact": not args.no_compact, "jobs": args.jobs, "seed_group": args.seed_group,
            # with --jobs > 1 the algorithms overlap: their own times add up to more than the wall time
            "core_time_s": round(sum(per_algo[a].get("wall_s", _wall(per_algo[a])) for a in per_algo), 3),
            "per_algo": per_algo}
    return report.write_all(out, [r for res in results for r in res["runs"]] + kept, meta)


def _wall(per_algo: dict) -> float:
    """Wall time of one algorithm in a file written before `wall_s` was recorded."""
    return round(sum(per_algo.get(k, 0.0) for k in ("setup_s", "compile_s", "run_s")), 3)


def _reusable(previous: dict | None, algos, settings: dict, overrides: dict) -> dict:
    """The algorithms of `previous` that `--resume` keeps: run with the same seeds, budget,
    success length, update-counter mode and resolved config as this invocation would use."""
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
    """A rich bar per algorithm over the step budget on a terminal; in a log file (stderr not a
    terminal, e.g. `nohup` or CI) a plain line per algorithm (they may run side by side,
    `--jobs`) at most every `LOG_EVERY_S` seconds and when it finishes; a no-op when disabled."""

    LOG_EVERY_S = 30.0

    def __init__(self, enabled: bool, budget: int, algos):
        self.enabled, self.budget, self.algos = enabled, budget, algos
        self.tasks: dict = {}
        self.p = None

    def __enter__(self):
        if not self.enabled:
            return None
        console = _stderr_console()
        if not console.is_terminal:
            self.t0, self.last = time.perf_counter(), {}
            return self.log_line
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                          TextColumn("steps"), TimeElapsedColumn(), console=console)
        self.p.start()
        for a in self.algos:
            self.tasks[a] = self.p.add_task(f"{a:<14} done 0", total=self.budget)
        return self.update

    def update(self, algo: str, steps: int, done: int, n: int) -> None:
        self.p.update(self.tasks[algo], completed=self.budget if done == n else steps,
                      description=f"{algo:<14} done {done}/{n}")

    def log_line(self, algo: str, steps: int, done: int, n: int) -> None:
        now = time.perf_counter() - self.t0
        if done == n or now - self.last.get(algo, -self.LOG_EVERY_S) >= self.LOG_EVERY_S:
            self.last[algo] = now
            print(f"[{now:7.0f} s] {algo}: step {steps}/{self.budget} of the budget, {done}/{n} runs over",
                  file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        if self.p is not None:
            self.p.stop()
        return False


def _stderr_console():
    from rich.console import Console

    return Console(stderr=True)
