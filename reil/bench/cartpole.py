"""CartPole table of the paper: every algorithm x seed, seeds vectorised in one process.

`reil bench cartpole [--seeds 20] [--algos reil,reil-only-rl,hg-dagger,iarl] [--out DIR]
[--budget 50000] [--jobs N]` runs the engine of `reil train cartpole` for all seeds of an
algorithm at once (`reil.protocols.cartpole`: `vmap` over seeds, `lax.scan` over environment steps
and over the U/S updates), in chunks of `--chunk` steps, until every run has succeeded or used its
budget; `--seeds 1 --first-seed S` is `reil train cartpole --seed S`, run for run. With `--jobs N` up to N algorithms run side by side, each in a worker process pinned to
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

import numpy as np

from reil.supervisors.cartpole import SPEC_RULE
from reil.tasks import get_task

CARTPOLE = get_task("cartpole")  # budget and success length have their one home there
SUCCESS_LEN = CARTPOLE.success_len
DEFAULT_ALGOS = ("reil", "reil-only-rl", "hg-dagger", "iarl")
SEED_GROUP = 1  # see Protocol.seed_group: each seed computed as it is alone, so a row is `reil train --seed S`


def add_arguments(p) -> None:
    p.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 per algorithm")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--algos", default=",".join(DEFAULT_ALGOS), help="comma-separated algorithm names")
    p.add_argument("--out", default="runs/bench/cartpole", help="output directory")
    p.add_argument("--budget", type=int, default=CARTPOLE.budget, help="environment steps before a run counts as failed")
    p.add_argument("--chunk", type=int, default=500, help="environment steps per compiled call (progress, early stop)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field for every algorithm")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="a JSON or YAML mapping of config fields for every algorithm (`reil config show`); --set wins")
    p.add_argument("--success-len", type=int, default=CARTPOLE.success_len,
                   help="consecutive agent steps that end a run (the paper's protocol: 3000; smaller only for smoke tests)")
    p.add_argument("--resume", action="store_true",
                   help="keep the algorithms already in --out/results.json that were run with the same seeds, "
                        "budget and config, and run only the others (the files are written after every algorithm)")
    from reil.supervisors.cartpole import D_GOOD_SETS

    p.add_argument("--d-good", default=SPEC_RULE["d_good"], choices=tuple(D_GOOD_SETS),
                   help="the supervisor's acceptable set: the protocol's four-variable box (default) or the paper text's, which bounds only "
                        "|x| and |theta| (a diagnostic of the protocol)")
    p.add_argument("--handback", type=float, default=SPEC_RULE["handback"], metavar="SCALE",
                   help="the supervisor hands back once the state is inside D_good scaled by SCALE (default 1: "
                        "the paper's protocol, the first step inside; below 1: hysteresis, a diagnostic of the protocol)")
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
             keep_state: bool = False, d_good=None, expert=None, seed_group: int = SEED_GROUP) -> dict:
    """All `seeds` of `algo` side by side on the CartPole engine. Returns runs (one dict per
    seed), per-episode data, timings and, with `keep_state`, the final `RunState` and `StepLog`."""
    import jax

    from reil.metrics.episode import cartpole_success
    from reil.protocols.cartpole import episodes_from_logs, own_steps, run_seeds

    seeds = [int(s) for s in seeds]
    p, expert_params = make_protocol(algo, budget, overrides, shared_step, success_len, d_good, expert, seed_group)
    res = run_seeds(p, expert_params, seeds, chunk=chunk, compact=compact, progress=progress, label=algo)
    env = res["env"]
    if not env.finite.all():
        bad = [s for s, f in zip(seeds, env.finite) if not f]
        raise RuntimeError(f"{algo}: a loss became NaN/inf in seed(s) {bad}")
    eps = episodes_from_logs(res["log"])
    pre = p.config.pretrain_demo_steps  # demonstration steps count as environment and supervised steps
    runs = []
    for i, s in enumerate(seeds):
        e = eps[i]
        # the per-step record and the carry are two views of the same run: they must agree
        assert pre + sum(e["lengths"]) == int(env.env_steps[i]) and pre + sum(e["supervised"]) == int(env.supervised_steps[i])
        assert len(e["lengths"]) == int(env.episode[i])
        assert any(cartpole_success(f, p.success_len) for f in e["f_demo"]) == bool(env.success[i])
        runs.append({"algo": algo, "seed": s, "success": bool(env.success[i]),
                     "supervised_steps": int(env.supervised_steps[i]), "env_steps": int(env.env_steps[i]),
                     "episodes": int(env.episode[i]), "wall_time_s": round(float(res["finish_time"][i]), 3),
                     "episode_lengths": e["lengths"], "episode_supervised_steps": e["supervised"]})
    out = {"algo": algo, "runs": runs, "setup_s": round(res["setup_s"], 3), "compile_s": round(res["compile_s"], 3),
           "run_s": round(res["run_s"], 3), "steps_run": res["steps_run"], "seeds": len(seeds),
           "batch_sizes": res["batch_sizes"], "config": p.config.to_dict(), "shared_step": shared_step}
    if keep_state:
        run = res["state"]
        if shared_step and not pre:
            run = run._replace(learner=run.learner._replace(step=jax.numpy.asarray(own_steps(p, env.env_steps))))
        out["state"], out["log"] = run, res["log"]
    return out


def _machine() -> dict:
    import jax

    return {"platform": platform.platform(), "python": platform.python_version(), "processor": platform.processor(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__, "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()]}


def run(args) -> dict:
    from reil.bench import report
    from reil.algorithms.config import typed_overrides
    from reil.errors import config_overrides
    from reil.supervisors.cartpole import expert_record, make_d_good

    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    if not algos:
        raise ValueError("--algos is empty")
    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    overrides = typed_overrides(config_overrides(args.config, args.set))  # typed: results.json records them
    if args.authors_code:
        from reil.algorithms.config import AUTHORS_CODE

        overrides = {**AUTHORS_CODE, **overrides}
    supervisor = {"d_good": args.d_good, "handback": float(args.handback)}
    d_good = make_d_good(**supervisor)
    expert = expert_record(args.expert)
    from reil.data.buffer import MEMORY_LIMIT_BYTES, row_bytes

    for a in algos:  # validate every name before the first long run
        p, _ = make_protocol(a, args.budget, overrides, success_len=args.success_len, d_good=d_good,
                             expert=args.expert, seed_group=args.seed_group)
        # an algorithm's seeds hold their replay memories side by side (one vmapped state)
        need = len(seeds) * p.config.buffer_capacity * row_bytes(4, 1)
        if need > MEMORY_LIMIT_BYTES:
            raise ValueError(f"{a}: {len(seeds)} seeds x buffer_capacity={p.config.buffer_capacity} is "
                             f"{need / 2**30:.1f} GiB of replay memory, over the limit of "
                             f"{MEMORY_LIMIT_BYTES / 2**30:.0f} GiB (reil.data.buffer.MEMORY_LIMIT_BYTES)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    previous = report.read_results(out) if args.resume else None
    settings = {"seeds": seeds, "budget": args.budget, "success_len": args.success_len,
                "shared_step": True, "supervisor": supervisor, "expert": expert,
                "seed_group": args.seed_group}  # seed groups round differently: --resume compares them too
    reused = _reusable(previous, algos, settings, overrides)
    kept = [r for r in (previous or {}).get("runs", []) if r["algo"] not in algos]  # finished work stays

    todo = [a for a in algos if a not in reused]
    # run_algo's arguments: the settings a resume compares, plus how to run them
    work = {**{k: settings[k] for k in ("seeds", "budget", "success_len", "shared_step", "seed_group")},
            "chunk": args.chunk, "overrides": overrides, "d_good": d_good,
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
            # every run's own counts, successful or not: `--seeds 1 --first-seed S` prints those of
            # `reil train cartpole --seed S`
            "runs": [{k: r[k] for k in ("algo", "seed", "success", "supervised_steps", "env_steps", "episodes")}
                     for r in runs],
            "timing": {r["algo"]: {k: r[k] for k in ("compile_s", "run_s", "steps_run")} for r in results},
            "files": files}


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

    # in --algos order: list the slowest first, so that the last to finish is not a long one started late
    for (a, _), res in run_pinned(_worker, [(a, work) for a in todo], jobs, progress):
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
            "overrides": overrides, "chunk": args.chunk, "shared_step": True,
            "success_len": args.success_len, "supervisor": results[0]["supervisor"], "expert": results[0]["expert"],
            "jobs": args.jobs, "seed_group": args.seed_group,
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
