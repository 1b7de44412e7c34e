"""Navigation table of the paper: online / offline IIL with MimeticSNAIL on OA or TH.

`reil bench nav --task oa|th --mode online|offline --algos reil,reil-only-bc,hg-dagger
--episodes 100 --seeds 1 --out DIR` runs `reil.protocols.nav` per algorithm and seed
and writes to `--out`:

- `results.json`: `meta` (command, sizes, config of every algorithm, times), `runs` (per run
  its per-episode rows and `summary`), `summary` (per mode and algorithm, `summarize_runs` over
  seeds), `tests` (Welch t-tests between algorithm pairs per metric, on the pooled episodes);
- `table.md`: ours beside the paper's Table "Mobile Robot Navigation Results";
- `results.png`: like the paper's "Obstacle avoidance results": episode length over episodes,
  angular acceleration over cumulative supervised steps, supervised steps per episode, moving
  average over `MOVING_AVERAGE` episodes (fewer when a run is shorter).

Offline mode (paper: "offline runs train on all online data"): for each seed, every listed
algorithm first runs the online protocol; all their episodes are pooled; then a fresh learner
per algorithm trains `--offline-epochs` passes over the pool and is evaluated for
`--eval-episodes` episodes with the supervisor watching. Both the online and offline rows go
to the table. An offline run's entry also keeps `train_curve`: updates, seconds, losses and Q
at each tenth of its training (also logged as it goes).

Nothing is lost when a long run stops: the two files are rewritten (atomically) after every
episode, the run in progress marked `"complete": false` and named in the table, and every online
run keeps a run directory `--out/runs/ALGO-sSEED` (checkpoint after every episode, metrics,
TensorBoard; `reil.protocols.nav`). The same command with `--resume` continues each run
from its last finished episode, exactly as if it had not stopped. Offline mode with
`--online-from DIR ...` trains on the finished online runs kept in those directories instead of
running them again. Runs made side by
side in separate processes (one algorithm per core) are combined with
`reil bench nav --merge DIR DIR ... --out DIR`, which checks that they share task, mode, sizes and
episode count.

The model sizes are `--preset paper|cpu` (`reil.protocols.nav.PRESETS`), the size flags
(`--latent`, `--tc-length`, ..., `--batch-size`) and `--set KEY=VALUE` for any other navigation
setting or config field, as in every navigation command; every value used is in
`meta.settings`, and the table says when the run is not the paper's protocol.
"""
from __future__ import annotations

import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from reil.bench.report import NAV_FIGURE_FILE, PAPER_COLOUR, _colours, _pyplot, _save
from reil.data import machine
from reil.data.atomic import atomic_write

DEFAULT_ALGOS = ("reil", "reil-only-bc", "hg-dagger")
MOVING_AVERAGE = 10
RESULTS_FILE, TABLE_FILE, FIGURE_FILE = "results.json", "table.md", "results.png"
METRIC_COLUMNS = ("action_error", "supervised_steps", "episode_length", "angular_acceleration")
LABELS = {"reil": "ReIL", "reil-only-bc": "ReIL (Only BC)", "reil-pretrained": "ReIL (Pre-trained)",
          "hg-dagger": "HG-DAgger", "hg-dagger-pretrained": "HG-DAgger (Pre-trained)"}

# SPEC 4, paper Table "Mobile Robot Navigation Results": (task, mode, algo) ->
# error (mean, std), supervised/ep, steps/ep (mean, std), angular acc. (mean, std).
PAPER = {
    ("oa", "online", "reil"): ((0.29, 0.061), 3.65, (40.4, 1.783), (0.07, 0.016)),
    ("oa", "online", "reil-only-bc"): ((0.322, 0.063), 4.5, (46.17, 3.92), (0.081, 0.022)),
    ("oa", "online", "reil-pretrained"): ((0.27, 0.058), 3.58, (35.28, 0.918), (0.063, 0.02)),
    ("oa", "online", "hg-dagger"): ((0.285, 0.062), 4.58, (35.64, 0.846), (0.14, 0.057)),
    ("oa", "offline", "reil"): ((0.247, 0.034), 0.27, (35.73, 1.062), (0.056, 0.009)),
    ("oa", "offline", "hg-dagger"): ((0.307, 0.055), 1.00, (35.87, 0.46), (0.158, 0.022)),
    ("th", "online", "reil"): ((0.301, 0.079), 2.72, (19.98, 1.493), (0.086, 0.024)),
    ("th", "online", "reil-only-bc"): ((0.317, 0.082), 3.06, (22.55, 3.02), (0.085, 0.022)),
    ("th", "offline", "reil"): ((0.288, 0.058), 0.0, (17.47, 0.61), (0.09, 0.028)),
    ("th", "offline", "hg-dagger"): ((0.277, 0.039), 0.0, (17.73, 0.64), (0.128, 0.027)),
}


def add_arguments(p) -> None:
    p.add_argument("--task", default="oa", help="oa or th; several (oa,th) alternate episodes in one multi-task model")
    p.add_argument("--mode", choices=("online", "offline"), default="online")
    p.add_argument("--algos", default=",".join(DEFAULT_ALGOS), help="comma-separated algorithm names")
    p.add_argument("--episodes", type=int, default=100, help="online episodes per run (the paper: 100)")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--out", default="runs/bench/nav", help="output directory (the committed tables were written "
                   "to docs/results/nav/... with an explicit --out)")
    p.add_argument("--offline-epochs", type=int, default=100, help="offline: passes over the pooled online data")
    p.add_argument("--eval-episodes", type=int, default=20, help="offline: evaluation episodes per algorithm")
    from reil.protocols.nav_settings import add_nav_options

    add_nav_options(p, preset="paper", with_set=True)
    p.add_argument("--max-steps", type=int, default=None, help="steps per episode (the env's limit: 75)")
    p.add_argument("--resume", action="store_true",
                   help="continue the online runs kept in --out/runs from their last finished episode")
    p.add_argument("--online-from", nargs="+", metavar="DIR", default=None,
                   help="offline: take the online runs from these earlier --out directories (DIR/runs/ALGO-sSEED, "
                        "finished) instead of running them")
    p.add_argument("--pool-algos", default=None,
                   help="offline: the algorithms whose online runs are pooled for training (default: --algos); "
                        "e.g. all three online runs pooled, with --algos reil,hg-dagger trained offline on them")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="online: every (algorithm, seed) run as a Ray task, one core each, on a local Ray of --jobs "
                        "workers (default: one per core) or, with ADDRESS, on the Ray cluster there (docs/cluster.md; "
                        "each run keeps its run directory under --out, so on a cluster --out must be a directory "
                        "every machine can write, e.g. NFS); the runs are the same as in one process")
    p.add_argument("--jobs", type=int, default=1,
                   help="online: N > 1 runs up to N (algorithm, seed) runs at once on a local Ray of N workers, as "
                        "`reil bench cartpole --jobs`; 1 (default): one after the other in this process")
    p.add_argument("--merge", nargs="+", metavar="DIR", default=None,
                   help="run nothing: combine the results.json of these directories into --out")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def _settings(args):
    from reil.protocols.nav_settings import nav_settings

    return nav_settings(args, **({} if args.max_steps is None else {"max_steps": args.max_steps}))


def _is_paper_protocol(args, settings) -> bool:
    return settings.is_paper() and args.episodes == 100 and len(_tasks(args)) == 1


def _tasks(args) -> tuple[str, ...]:
    from reil.errors import UserError
    from reil.protocols.nav_settings import parse_tasks

    try:
        return parse_tasks(args.task)
    except ValueError as e:
        raise UserError(str(e)) from None


def _algos(spec: str) -> list[str]:
    from reil.algorithms.config import VARIANTS
    from reil.errors import UserError

    algos = list(dict.fromkeys(a.strip() for a in spec.split(",") if a.strip()))
    bad = [a for a in algos if a not in VARIANTS]
    if not algos or bad:
        raise UserError(f"unknown algorithm(s) {', '.join(bad)}; choose from {', '.join(VARIANTS)}")
    if any(a.endswith("pretrained") for a in algos):
        raise UserError("the -pretrained variants are not part of the navigation protocol yet")
    return algos


def run(args) -> dict:
    from reil.errors import UserError
    from reil.data.rundir import CHECKPOINT_FILE
    from reil.protocols.nav import evaluate, make_learner, merge_memories, run_online, train_offline
    from reil.metrics.nav import summarize

    if args.merge:
        return _printed(merge(args.merge, Path(args.out), figures=not args.no_figures), str(args.out))
    tasks, algos = _tasks(args), _algos(args.algos)
    if args.episodes < 1 or args.seeds < 1:
        raise UserError("--episodes and --seeds must be >= 1")
    settings = _settings(args)
    if (args.online_from or args.pool_algos) and args.mode != "offline":
        raise UserError("--online-from and --pool-algos are about offline training; they need --mode offline")
    if args.jobs < 1:
        raise UserError(f"--jobs must be >= 1, got {args.jobs}")
    side_by_side = args.jobs > 1 or args.ray is not None
    if side_by_side and args.mode != "online":
        raise UserError("--jobs and --ray run online runs side by side; for offline tables run the online half "
                        "with them, then --mode offline --online-from it (docs/nav.md)")
    if args.ray not in (None, "local") and args.jobs > 1:
        raise UserError("--jobs sizes a local Ray; a cluster (--ray ADDRESS) has the size it was started with")
    if side_by_side:  # before anything is written
        from reil.bench.parallel import import_ray

        import_ray()
    pool_algos = _algos(args.pool_algos) if args.pool_algos else algos
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    log = (lambda *a: None) if args.no_progress else (lambda *a: print(*a, file=sys.stderr, flush=True))
    out = Path(args.out)
    meta = {
        "command": _command(),
        "task": ",".join(tasks), "mode": args.mode, "algos": algos, "episodes": args.episodes, "seeds": seeds,
        "offline_epochs": args.offline_epochs if args.mode == "offline" else None,
        "eval_episodes": args.eval_episodes if args.mode == "offline" else None,
        "pool_algos": pool_algos if args.mode == "offline" else None,
        "settings": settings.to_dict(), "seq_len": settings.seq_len,
        "configs": {a: make_learner(a, settings).config.to_dict() for a in algos},
        "paper_protocol": _is_paper_protocol(args, settings),
        "moving_average": MOVING_AVERAGE, "wall_s": 0.0, "complete": False,
        "machine": machine.describe(),
    }
    # a resumed table's time includes the earlier processes' (the runs themselves count theirs)
    earlier_s = _earlier_wall_s(out) if args.resume else 0.0
    t0 = time.perf_counter()
    runs = []

    def checkpoint(*unfinished):
        meta["wall_s"] = earlier_s + time.perf_counter() - t0
        write_results(runs + list(unfinished), meta, out, figures=False)

    if side_by_side:
        _online_side_by_side(args, algos, seeds, tasks, settings, out, log, runs, checkpoint)
    for seed in seeds if not side_by_side else []:
        online = {}
        for algo in dict.fromkeys(algos + (pool_algos if args.mode == "offline" else [])):
            def progress(run, algo=algo, seed=seed):
                _log_episode(log, algo, seed, run.episodes[-1], run.restored)
                if algo in algos:
                    checkpoint(_run_entry(algo, seed, "online", tasks, list(run.episodes), run.wall_s,
                                          complete=False))
            try:
                run_dir = _online_run_dir(args, out, algo, seed)
                if (run_dir / CHECKPOINT_FILE).exists():
                    log(f"[{algo} seed {seed}] {run_dir}: loading the episodes kept there")
                r = run_online(algo, tasks, args.episodes, seed, settings, progress=progress, run_dir=run_dir)
                if r.restored == len(r.episodes) > 0:
                    log(f"[{algo} seed {seed}] {run_dir}: all {r.restored} episodes kept, finished")
            except ValueError as e:  # RunDirError included: a foreign or corrupt run directory
                raise UserError(str(e)) from None
            if len(r.episodes) < args.episodes:  # only with --online-from, which refuses unfinished runs
                raise UserError(f"{run_dir} has {len(r.episodes)} of {args.episodes} episodes")
            online[algo] = r
            if algo in algos:  # a pooled run's own row belongs to the table that lists it
                runs.append(_run_entry(algo, seed, "online", tasks, r.episodes, r.wall_s))
        if args.mode == "offline":
            pool = merge_memories([online[a].memory for a in pool_algos])
            for algo in algos:
                curve = _tenths(log, f"[{algo} seed {seed}] offline")
                learner, state, train_s = train_offline(algo, pool, args.offline_epochs, seed, settings,
                                                        progress=curve)
                t_eval = time.perf_counter()
                rows = evaluate(learner, state, tasks, args.eval_episodes, seed, settings,
                                demos=online[algo].demos)
                log(f"[{algo} seed {seed}] offline: trained {train_s:.1f}s on {int(pool.size)} episodes, "
                    f"eval {summarize(rows)['episode_length']['mean']:.1f} steps/ep")
                runs.append(_run_entry(algo, seed, "offline", tasks, rows, time.perf_counter() - t_eval,
                                       train_wall_s=train_s, pool_episodes=int(pool.size), pool_algos=pool_algos,
                                       train_curve=curve.curve))
                checkpoint()
    meta["complete"] = True
    meta["wall_s"] = earlier_s + time.perf_counter() - t0
    return _printed(write_results(runs, meta, out, figures=not args.no_figures), str(out))


RUNS_DIR = "runs"


def _log_episode(log, algo: str, seed: int, row: dict, restored: int) -> None:
    if restored and row["episode"] == restored:
        log(f"[{algo} seed {seed}] continued after the {restored} episodes kept")
    log(f"[{algo} seed {seed}] ep {row['episode']} {row['task']} len {row['episode_length']:.0f} "
        f"sup {row['supervised_steps']:.0f} err {row['action_error']:.3f} "
        f"ok {row['success']} train {row['train_wall_s']:.1f}s")


def _online_side_by_side(args, algos, seeds, tasks, settings, out: Path, log, runs: list, checkpoint) -> None:
    """`--jobs N`, `--ray`: every (algorithm, seed) online run as a Ray task. Each run
    keeps its run directory as in one process, so `--resume` continues it either way. The table
    is rewritten after every episode of any run (the runs in progress marked incomplete); the
    finished runs are listed seed by seed in `--algos` order, as one process lists them."""
    from reil.bench.parallel import run_tasks
    from reil.errors import UserError

    order = {(a, s): i for i, (s, a) in enumerate((s, a) for s in seeds for a in algos)}
    # absolute: a Ray worker's working directory is not this one
    items = [(a, s, tuple(tasks), args.episodes, settings, str(_online_run_dir(args, out, a, s).resolve()))
             for (a, s) in sorted(order, key=order.get)]
    unfinished: dict = {}
    finished: set = set()

    def write() -> None:
        runs.sort(key=lambda r: order[(r["algo"], r["seed"])])
        checkpoint(*(unfinished[k] for k in sorted(unfinished, key=order.get)))

    def progress(algo, seed, new_episodes, wall_s, restored) -> None:
        if (algo, seed) in finished:  # the queue may deliver a run's last episode after its result
            return
        # a worker sends only the episodes it has not sent before: add them to what it sent
        episodes = [*unfinished.get((algo, seed), {}).get("episodes", []), *new_episodes]
        _log_episode(log, algo, seed, episodes[-1], restored)
        unfinished[(algo, seed)] = _run_entry(algo, seed, "online", tasks, episodes, wall_s, complete=False)
        write()

    failed = []
    address = None if args.ray in (None, "local") else args.ray
    workers = args.jobs if args.jobs > 1 else None
    for (algo, seed, *_, run_dir), res in run_tasks(_online_worker, items, address=address, workers=workers,
                                                    on_message=progress):
        unfinished.pop((algo, seed), None)
        finished.add((algo, seed))
        if isinstance(res, BaseException):
            log(f"[{algo} seed {seed}] failed: {res}")
            failed.append((algo, seed, res))
        else:
            if res["restored"] == len(res["episodes"]) > 0:
                log(f"[{algo} seed {seed}] {run_dir}: all {res['restored']} episodes kept, finished")
            runs.append(_run_entry(algo, seed, "online", tasks, res["episodes"], res["wall_s"]))
        write()
    if failed:  # the others' results are written; a run directory error is the user's to mend
        algo, seed, err = failed[0]
        if isinstance(err, ValueError):
            raise UserError(f"[{algo} seed {seed}] {err}") from None
        raise err


def _online_worker(item, report) -> dict:
    """One online run in a Ray task (`run_tasks`). After each episode the rows the parent has not
    had yet go to it (the kept ones of a resumed run with the first): the messages stay the size
    of an episode instead of growing with the run."""
    from reil.protocols.nav import run_online

    algo, seed, tasks, episodes, settings, run_dir = item
    sent = 0

    def progress(run) -> None:
        nonlocal sent
        report(algo, seed, run.episodes[sent:], run.wall_s, run.restored)
        sent = len(run.episodes)

    r = run_online(algo, list(tasks), episodes, seed, settings, run_dir=Path(run_dir), progress=progress)
    return {"episodes": list(r.episodes), "wall_s": r.wall_s, "restored": r.restored}


def _tenths(log, prefix: str):
    """A `train_offline` progress callback that logs each tenth of the updates with a time
    estimate and the losses and Q, and keeps those as the run's training curve (`.curve`)."""
    t0, curve = time.perf_counter(), []

    def report(done: int, total: int, metrics: dict) -> None:
        last = 10 * curve[-1]["updates"] // total if curve else 0
        if 10 * done // total > last:  # a new tenth reached
            elapsed = time.perf_counter() - t0
            curve.append({"updates": done, "wall_s": round(elapsed, 1), **{k: _r(v) for k, v in metrics.items()}})
            shown = " ".join(f"{k.split('/')[-1]} {v:.3g}" for k, v in metrics.items())
            log(f"{prefix}: {done}/{total} updates, {elapsed:.0f}s, about {elapsed * (total - done) / done:.0f}s left"
                f" | {shown}")
    report.curve = curve
    return report


def _earlier_wall_s(out: Path) -> float:
    try:
        return float(json.loads((out / RESULTS_FILE).read_text())["meta"]["wall_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


def _episodes_kept(run_dir: Path) -> int:
    """Episodes the run directory's checkpoint holds (0: none yet)."""
    from reil.data.rundir import RunDir

    if not (run_dir / "run.json").exists():
        return 0
    return int(RunDir.open(run_dir).load_counters().get("episodes", 0))


def _online_run_dir(args, out: Path, algo: str, seed: int) -> Path:
    """Where the online run of `algo`, `seed` is kept: a finished run under `--online-from`, or
    `out/runs/ALGO-sSEED` (refused when it holds an earlier run and `--resume` is not given)."""
    from reil.errors import UserError

    name = f"{algo}-s{seed}"
    if args.online_from:
        found = [Path(d) / RUNS_DIR / name for d in args.online_from if (Path(d) / RUNS_DIR / name).is_dir()]
        if not found:
            raise UserError(f"--online-from: no online run {name} in {', '.join(args.online_from)} "
                            f"(looked for DIR/{RUNS_DIR}/{name})")
        path = found[0]
        done = _episodes_kept(path)
        if done < args.episodes:
            raise UserError(f"--online-from: {path} is not finished ({done} of {args.episodes} episodes); "
                            "finish it with the command that made it and --resume")
        return path
    path = out / RUNS_DIR / name
    if path.exists() and any(path.iterdir()) and not args.resume:
        raise UserError(f"{path} holds an earlier run; pass --resume to continue it, or choose another --out")
    return path


def _command() -> str | None:
    """The command line that made the files, when it came from the CLI."""
    return "reil bench nav " + " ".join(sys.argv[3:]) if sys.argv[1:3] == ["bench", "nav"] else None


def _printed(result: dict, out: str) -> dict:
    """The compact JSON `reil bench nav` prints: where the files are, wall time, mean metrics."""
    return {"out": out, "wall_s": round(result["meta"]["wall_s"], 1),
            "summary": {m: {a: {k: _r(v["mean"]) for k, v in s.items()} for a, s in d.items()}
                        for m, d in result["summary"].items()}}


# The meta fields runs must share to be merged into one table: same protocol, same model.
MERGE_KEYS = ("task", "mode", "episodes", "offline_epochs", "eval_episodes", "pool_algos", "settings",
              "paper_protocol")


def merge(dirs, out: Path, figures: bool = True) -> dict:
    """Combine the runs of several `results.json` (e.g. one algorithm per core) into one table in
    `out`. Refuses sources whose protocol differs (`MERGE_KEYS`) or that hold the same
    (mode, algorithm, seed) twice; incomplete runs stay marked as such. Sources may differ in the
    settings that only change speed (`NavSettings.SPEED_ONLY`): `meta.settings` is the first
    source's, and `merged_from` keeps each source's values of those."""
    from reil.protocols.nav_settings import NavSettings

    sources = []
    for d in dirs:
        path = Path(d) / RESULTS_FILE
        if not path.exists():
            raise FileNotFoundError(f"--merge: no {RESULTS_FILE} in {d}")
        try:
            sources.append(json.loads(path.read_text()))
        except json.JSONDecodeError as e:
            raise ValueError(f"--merge: {path} is not valid JSON ({e})") from None
    first = sources[0]["meta"]
    for d, src in zip(dirs[1:], sources[1:]):
        diff = [k for k in MERGE_KEYS if _protocol(src["meta"], k) != _protocol(first, k)]
        if diff:
            raise ValueError(f"--merge: {d} differs from {dirs[0]} in {', '.join(diff)}; only runs of one "
                             "protocol make one table")
    runs, seen = [], set()
    for d, src in zip(dirs, sources):
        for r in src["runs"]:
            key = (r["mode"], r["algo"], r["seed"])
            if key in seen:
                raise ValueError(f"--merge: {key[1]} seed {key[2]} ({key[0]}) appears twice (again in {d})")
            seen.add(key)
            runs.append(r)
    meta = {k: v for k, v in first.items() if k not in ("command", "wall_s", "complete")}
    meta.update({
        "command": _command(),
        "algos": list(dict.fromkeys(r["algo"] for r in runs)),
        "seeds": sorted({r["seed"] for r in runs}),
        "configs": {k: v for src in sources for k, v in src["meta"].get("configs", {}).items()},
        "complete": all(src["meta"].get("complete", True) for src in sources),
        # the sources ran side by side, so the table's time is the sum of their single-process times
        "wall_s": sum(src["meta"]["wall_s"] for src in sources),
        "merged_from": [{"dir": str(d), "command": src["meta"].get("command"), "wall_s": src["meta"]["wall_s"],
                         "complete": src["meta"].get("complete", True),
                         "speed_settings": {k: (src["meta"].get("settings") or {}).get(k)
                                            for k in NavSettings.SPEED_ONLY}}
                        for d, src in zip(dirs, sources)],
    })
    return write_results(runs, meta, out, figures=figures)


def _protocol(meta: dict, key: str):
    """`meta[key]` as far as it decides the results: settings without the `SPEED_ONLY` ones
    (those only change how fast a run trains, so runs that differ in them still make one table;
    each source's values are kept in `merged_from`)."""
    from reil.protocols.nav_settings import NavSettings

    v = meta.get(key)
    return NavSettings.protocol(v) if key == "settings" and isinstance(v, dict) else v


def _run_entry(algo, seed, mode, tasks, rows, wall_s, complete=True, **extra) -> dict:
    from reil.metrics.nav import summarize

    return {"algo": algo, "seed": seed, "mode": mode, "task": ",".join(tasks), "episodes": rows,
            "summary": summarize(rows), "wall_s": wall_s, "complete": complete, **extra}


# ---------------------------------------------------------------------- files
def _r(x, n=4):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else round(float(x), n)


def _clean(o):
    """JSON without NaN (null instead): the files stay valid JSON."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return None if not math.isfinite(float(o)) else float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def summaries(runs: list[dict]) -> dict:
    """`{mode: {algo: summarize_runs(...)}}` over seeds."""
    from reil.metrics.nav import summarize_runs

    out: dict = {}
    for mode in dict.fromkeys(r["mode"] for r in runs):
        out[mode] = {}
        for algo in dict.fromkeys(r["algo"] for r in runs if r["mode"] == mode):
            out[mode][algo] = summarize_runs([r["episodes"] for r in runs if r["mode"] == mode and r["algo"] == algo])
    return out


def t_tests(runs: list[dict]) -> list[dict]:
    """Welch t-tests between every algorithm pair of a mode, per metric, over the pooled episodes."""
    from reil.metrics.stats import welch_t_test

    out = []
    for mode in dict.fromkeys(r["mode"] for r in runs):
        algos = list(dict.fromkeys(r["algo"] for r in runs if r["mode"] == mode))
        for a, b in itertools.combinations(algos, 2):
            for m in METRIC_COLUMNS:
                xa = [e[m] for r in runs if r["mode"] == mode and r["algo"] == a for e in r["episodes"]]
                xb = [e[m] for r in runs if r["mode"] == mode and r["algo"] == b for e in r["episodes"]]
                na = int(np.sum(~np.isnan(np.asarray(xa, float))))
                nb = int(np.sum(~np.isnan(np.asarray(xb, float))))
                res = welch_t_test(xa, xb)
                # p to 4 significant digits, not 4 decimals: a small p prints as 1.93e-15, not 0
                t, p = _r(res["t"]), (None if res["p"] is None else float(f"{res['p']:.4g}"))
                out.append({"mode": mode, "a": a, "b": b, "metric": m, "n_a": na, "n_b": nb, "t": t, "p": p})
    return out


def _fmt(mean, std=None, n=3) -> str:
    if mean is None or (isinstance(mean, float) and not math.isfinite(mean)):
        return "-"
    s = f"{mean:.{n}f}"
    if std is not None and math.isfinite(std):
        s += f" ({std:.{n}f})"
    return s


def table_md(runs: list[dict], meta: dict, summary: dict, tests: list[dict]) -> str:
    task = meta["task"]
    lines = [f"# Navigation results (`reil bench nav`), task {task.upper()}", ""]
    if not meta.get("paper_protocol"):
        s = meta["settings"]
        lines += ["**Reduced protocol - not comparable number for number with the paper.** "
                  f"{meta['episodes']} online episodes (paper: 100), seeds {meta['seeds']}, latent {s['latent']}, "
                  f"TCBlock length {s['tc_length']} / filters {s['tc_filters']}, critic hidden {s['critic_hidden']}, "
                  f"batch {s['batch_size'] or 32}, epochs/episode {s['epochs_per_episode'] or 10}, "
                  f"demonstration: {s['demo']}.", ""]
    unfinished = [r for r in runs if not r.get("complete", True)]
    if unfinished:
        lines += ["**Incomplete:** " + "; ".join(
            f"{LABELS.get(r['algo'], r['algo'])} seed {r['seed']} ({r['mode']}) has {len(r['episodes'])} of "
            f"{meta['episodes'] if r['mode'] == 'online' else meta.get('eval_episodes')} episodes "
            "(still running, or stopped)" for r in unfinished) + ".", ""]
    lines += ["Mean (std). Ours: per-episode metrics averaged per run, then mean and std over runs "
              "(one run: std over its episodes). Error: action error on agent steps; supervised/ep and steps/ep: "
              "per episode; angular acc.: `1/T sum |omega_t - omega_{t-1}|`.", "",
              "| task | mode | algorithm | source | error | supervised/ep | steps/ep | angular acc. | success |",
              "|---|---|---|---|---|---|---|---|---|"]
    for mode, per_algo in summary.items():
        for algo, s in per_algo.items():
            rs = [r for r in runs if r["mode"] == mode and r["algo"] == algo]
            if len(rs) == 1:  # one run: the spread over its episodes says more than a NaN over runs
                s = rs[0]["summary"]
            ok = sum(e["success"] for r in rs for e in r["episodes"])
            n = sum(len(r["episodes"]) for r in rs)
            m = {k: (s[k]["mean"], s[k]["std"]) for k in METRIC_COLUMNS}
            lines.append(f"| {task.upper()} | {mode} | {LABELS.get(algo, algo)} | ours | {_fmt(*m['action_error'])} | "
                         f"{_fmt(m['supervised_steps'][0], None, 2)} | {_fmt(*m['episode_length'], n=2)} | "
                         f"{_fmt(*m['angular_acceleration'])} | {ok}/{n} |")
            p = PAPER.get((task, mode, algo))
            if p is not None:
                lines.append(f"| {task.upper()} | {mode} | {LABELS.get(algo, algo)} | paper | {_fmt(*p[0])} | "
                             f"{p[1]:.2f} | {_fmt(*p[2], n=2)} | {_fmt(*p[3])} | - |")
    lines += ["", "## Welch t-tests (two-tailed, unequal variances, pooled episodes)", "",
              "| mode | a | b | metric | n_a | n_b | t | p |", "|---|---|---|---|---|---|---|---|"]
    for t in tests:
        tv = "-" if t["t"] is None else f"{t['t']:.3f}"
        pv = "-" if t["p"] is None else f"{t['p']:.3g}"
        lines.append(f"| {t['mode']} | {t['a']} | {t['b']} | {t['metric']} | {t['n_a']} | {t['n_b']} | {tv} | {pv} |")
    lines += _blocks_md(runs)
    wall = f"Wall time {meta['wall_s']:.0f} s"
    if meta.get("merged_from"):
        wall += (f", the sum of {len(meta['merged_from'])} merged runs made side by side ("
                 + ", ".join(f"{m['wall_s']:.0f} s" for m in meta["merged_from"]) + ")")
    lines += ["", f"{wall}. Settings and configs: `{RESULTS_FILE}` (`meta`).", ""]
    return "\n".join(lines)


def _blocks_md(runs: list[dict], n: int = MOVING_AVERAGE) -> list[str]:
    """How each online run changes over its episodes: steps/ep, angular acceleration,
    supervised/ep (and the take-over causes behind them, where recorded) and successes per
    block of `n` episodes."""
    online = [r for r in runs if r["mode"] == "online" and len(r["episodes"]) > n]
    if not online:
        return []
    out = ["", f"## Over the run: blocks of {n} episodes", "",
           "steps/ep, angular acc., supervised/ep, successes; `why`: supervised steps per take-over cause "
           "(`takeovers` in the rows).", "",
           "| run | episodes | steps/ep | angular acc. | supervised/ep | success | why |",
           "|---|---|---|---|---|---|---|"]
    for r in online:
        eps = r["episodes"]
        for lo in range(0, len(eps), n):
            b = eps[lo:lo + n]
            why: dict = {}
            for e in b:
                for t in e["takeovers"]:
                    k = "+".join(t["why"] or ["reset"])
                    why[k] = why.get(k, 0) + t["steps"]
            causes = [f"{k} {v}" for k, v in sorted(why.items(), key=lambda kv: -kv[1])]
            cause = ", ".join(causes) or "-"
            out.append(f"| {LABELS.get(r['algo'], r['algo'])} seed {r['seed']} | {lo}-{lo + len(b) - 1} | "
                       f"{np.mean([e['episode_length'] for e in b]):.1f} | "
                       f"{np.mean([e['angular_acceleration'] for e in b]):.3f} | "
                       f"{np.mean([e['supervised_steps'] for e in b]):.1f} | "
                       f"{sum(bool(e['success']) for e in b)}/{len(b)} | {cause} |")
    return out


def moving_average(x, n: int = MOVING_AVERAGE) -> np.ndarray:
    """Trailing mean over up to `n` values (the first points average what exists so far)."""
    x = np.asarray(x, float)
    c = np.cumsum(np.insert(x, 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - n, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def figure(runs: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    for r in runs:
        if r["mode"] != "online":
            continue
        eps = r["episodes"]
        lab = f"{LABELS.get(r['algo'], r['algo'])} (seed {r['seed']})"
        ln = [e["episode_length"] for e in eps]
        sup = [e["supervised_steps"] for e in eps]
        acc = [e["angular_acceleration"] for e in eps]
        ax[0].plot(np.arange(1, len(ln) + 1), moving_average(ln), label=lab)
        ax[1].plot(np.cumsum(sup), moving_average(acc), label=lab)
        ax[2].plot(np.arange(1, len(sup) + 1), moving_average(sup), label=lab)
    ax[0].set(xlabel="episode", ylabel="episode length (steps)")
    ax[1].set(xlabel="cumulative supervised steps", ylabel="angular acceleration")
    ax[2].set(xlabel="episode", ylabel="supervised steps per episode")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.suptitle(f"{title} (moving average n = {MOVING_AVERAGE})")
    fig.tight_layout()
    fig.set_dpi(110)
    _save(fig, path)


def write_results(runs: list[dict], meta: dict, out: Path, figures: bool = True) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    summary, tests = summaries(runs), t_tests(runs)
    result = _clean({"meta": meta, "summary": summary, "tests": tests, "runs": runs})
    # atomic: rewritten after every episode of a multi-hour run, and a crash mid-write must not
    # take the finished episodes with it
    atomic_write(out / RESULTS_FILE, json.dumps(result, indent=1).encode())
    atomic_write(out / TABLE_FILE, table_md(runs, meta, summary, tests).encode())
    if figures:
        name = {"oa": "Obstacle avoidance", "th": "Target hitting"}.get(meta["task"], meta["task"])
        figure(runs, out / FIGURE_FILE, f"{name} results")
        nav_figure(result, out)  # per-episode supervised steps and length, the paper's values beside
    return result


def nav_figure(result: dict, path: Path) -> Path:
    """`result`: a navigation `results.json` (`reil bench nav`). Rows plotted: the table's own
    mode, so an offline table shows its evaluation episodes. One column per algorithm; top,
    supervised steps per episode, bottom, episode length; the paper's values (SPEC 4,
    `reil.bench.nav.PAPER`) as dashed lines, its std of steps/ep as a band. Returns the path;
    `path` may be the results directory (then `NAV_FIGURE_FILE` in it)."""
    plt = _pyplot()
    path = Path(path)
    if path.is_dir():
        path = path / NAV_FIGURE_FILE
    meta = result["meta"]
    mode = meta["mode"]
    runs = nav_runs(result)
    algos = list(dict.fromkeys(r["algo"] for r in runs))
    colour = _colours(algos)
    task = meta["task"]
    fig, axes = plt.subplots(2, max(len(algos), 1), figsize=(4.6 * max(len(algos), 1) + 1.2, 6.8), dpi=120,
                             sharex=True, sharey="row", squeeze=False)
    limit = (meta.get("settings") or {}).get("max_steps")
    for j, a in enumerate(algos):
        top, bottom = axes[0, j], axes[1, j]
        rs = [r for r in runs if r["algo"] == a]
        for k, r in enumerate(rs):
            eps = r["episodes"]
            x = np.arange(1, len(eps) + 1)
            ok = np.array([bool(e["success"]) for e in eps])
            shade = colour[a] if len(rs) == 1 else plt.get_cmap("tab20")(2 * j + (k % 2))
            for ax, key in ((top, "supervised_steps"), (bottom, "episode_length")):
                y = np.array([np.nan if e[key] is None else e[key] for e in eps], float)
                ax.plot(x, y, "-", color=shade, lw=0.8, alpha=0.5)
                ax.plot(x[ok], y[ok], "o", color=shade, ms=3.5)
                ax.plot(x[~ok], y[~ok], "x", color="red", ms=6, mew=1.5)
                if len(eps) >= 2 * MOVING_AVERAGE:
                    ax.plot(x, moving_average(y), color=shade, lw=2.2)
        p = PAPER.get((task, mode, a))
        if p is not None:
            _paper_line(top, p[1], f"paper {p[1]:g}")
            m, sd = p[2]
            bottom.axhspan(m - sd, m + sd, color=PAPER_COLOUR, alpha=0.1, lw=0)
            _paper_line(bottom, m, f"paper {m:g} (std {sd:g})")
        if limit:
            bottom.axhline(limit, color="0.5", ls=":", lw=1)
        n_ok = sum(bool(e["success"]) for r in rs for e in r["episodes"])
        n = sum(len(r["episodes"]) for r in rs)
        seeds = ", ".join(str(r["seed"]) for r in rs)
        top.set_title(f"{LABELS.get(a, a)}, seed {seeds}: {n_ok}/{n} episodes successful", fontsize=10)
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
            ax.xaxis.set_major_locator(plt.matplotlib.ticker.MaxNLocator(integer=True, steps=[1, 2, 5, 10]))
        bottom.set_xlabel("evaluation episode (after offline training)" if mode == "offline" else "online episode")
    axes[0, 0].yaxis.set_major_locator(plt.matplotlib.ticker.MaxNLocator(integer=True))
    axes[0, 0].set_ylabel("supervised steps per episode")
    axes[1, 0].set_ylabel("episode length (environment steps)")
    for row in axes:
        hi = row[0].get_ylim()[1]
        row[0].set_ylim(-0.03 * hi, hi)  # markers at 0 (no supervision) stay whole
    legend = [plt.Line2D([], [], ls="", marker="o", color="0.3", ms=4, label="episode: success"),
              plt.Line2D([], [], ls="", marker="x", color="red", ms=6, mew=1.5, label="episode: failure"),
              plt.Line2D([], [], color="0.3", lw=2.2, label=f"trailing mean over {MOVING_AVERAGE} episodes"),
              plt.Line2D([], [], color=PAPER_COLOUR, ls="--", lw=1.4, label="paper (band: its std)")]
    if limit:
        legend.append(plt.Line2D([], [], color="0.5", ls=":", lw=1, label=f"episode limit ({limit} steps)"))
    fig.legend(handles=legend, loc="lower center", ncol=len(legend), fontsize=8.5, frameon=False)
    name = {"oa": "Obstacle avoidance", "th": "Target hitting"}.get(task, task)
    what = ("evaluation episodes of the agents trained offline\non the pooled online data" if mode == "offline"
            else "online episodes")
    fig.suptitle(f"{name} ({task.upper()}), {what}" + ("" if meta.get("paper_protocol") else " (reduced protocol)"),
                 fontsize=12)
    fig.tight_layout(rect=(0, 0.05, 1, 0.98))
    _save(fig, path)
    return path


def nav_runs(result: dict) -> list[dict]:
    """The runs `nav_figure` plots: those of the table's mode with episodes. An offline table
    also holds the online runs its pool came from; it is about the offline evaluation."""
    return [r for r in result["runs"] if r["mode"] == result["meta"]["mode"] and r["episodes"]]


def _paper_line(ax, y: float, text: str) -> None:
    ax.axhline(y, color=PAPER_COLOUR, ls="--", lw=1.4)
    ax.annotate(text, (0.01, y), xycoords=("axes fraction", "data"), xytext=(0, 3), textcoords="offset points",
                fontsize=8, va="bottom", bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7})
