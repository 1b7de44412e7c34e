"""Files of `reil bench cartpole`: `results.json`, `table.md` (ours beside the paper's Table
"Simulated Cartpole Results", Welch t-tests) and the figure "supervised steps vs performance".

Statistics, as in the paper's table: supervised steps of the *successful* runs only, mean and
sample standard deviation (ddof=1; the paper does not say which), and the success count. Beside
them, robust to the few runs that need thousands: the interquartile mean (IQM) of the same
samples with a 95% percentile bootstrap confidence interval (`iqm`, `iqm_ci`).
"""
from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

from reil.data.atomic import atomic_write
from reil.envs.cartpole import MAX_EPISODE_STEPS

RESULTS_FILE = "results.json"
TABLE_FILE = "table.md"
FIGURE_FILE = "supervised_vs_performance.png"
MOVING_AVERAGE = 10  # episodes, as the paper's Fig. "Simulation results"
IQM_CONFIDENCE = 0.95
IQM_RESAMPLES = 10_000
IQM_SEED = 0  # the bootstrap's resampling seed: the same file gives the same interval

# Paper Table "Simulated Cartpole Results" (SPEC 3): mean, std of supervised steps over successful
# runs, successes, runs.
PAPER = {
    "reil": (270.7, 53.21, 20, 20),
    "reil-only-rl": (978.667, 393.26, 3, 4),
    "hg-dagger": (251.6, 45.144, 20, 20),
    "iarl": (411.27, 267.731, 16, 20),
}
LABELS = {"reil": "ReIL", "reil-ask": "ReIL-ask", "reil-only-rl": "ReIL (Only RL)", "reil-only-bc": "ReIL (Only BC)",
          "hg-dagger": "HG-DAgger", "iarl": "IARL"}


def _algos(runs) -> list[str]:
    return list(dict.fromkeys(r["algo"] for r in runs))


def _mean_std(x) -> tuple[float | None, float | None]:
    x = np.asarray(x, float)
    if len(x) == 0:
        return None, None
    return float(x.mean()), (float(x.std(ddof=1)) if len(x) > 1 else None)


def iqm(x) -> float | None:
    """Interquartile mean: the mean of the middle half, `scipy.stats.trim_mean(x, 0.25)` (as
    rliable; with n not a multiple of 4, floor(n/4) values are cut at each end)."""
    from scipy import stats

    x = np.asarray(x, float)
    return float(stats.trim_mean(x, 0.25)) if len(x) else None


def iqm_ci(x, confidence: float = IQM_CONFIDENCE, n_resamples: int = IQM_RESAMPLES,
           seed: int = IQM_SEED) -> tuple[float, float] | None:
    """Percentile bootstrap confidence interval of `iqm(x)` (`scipy.stats.bootstrap`,
    `method="percentile"`: BCa's jackknife breaks down on the constant or tiny samples a table
    can hold); None for fewer than two values."""
    from scipy import stats

    x = np.asarray(x, float)
    if len(x) < 2:
        return None
    if np.ptp(x) == 0:  # every resample has the same IQM
        return float(x[0]), float(x[0])
    res = stats.bootstrap((x,), lambda a, axis: stats.trim_mean(a, 0.25, axis=axis), vectorized=True,
                          method="percentile", confidence_level=confidence, n_resamples=n_resamples,
                          rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def supervised_in_full_episodes(run: dict, limit: int = MAX_EPISODE_STEPS) -> int | None:
    """Supervised steps of `run` spent in episodes that lasted the whole episode limit.

    Such an episode balanced the pole to the end but was not a success because the supervisor
    took over on the way: the agent kept drifting out of `D_good` and back. It tells apart the
    two ways supervised steps pile up - take-overs in short episodes that end in a fall, and
    repeated take-overs at the edge of `D_good` by an agent that nearly balances. `None` when
    the run has no per-episode lists.
    """
    if "episode_lengths" not in run:
        return None
    return int(sum(s for n, s in zip(run["episode_lengths"], run["episode_supervised_steps"]) if n >= limit))


def summary(runs: list[dict]) -> dict:
    """Per algorithm: success count, runs, supervised steps mean/std over successful runs, and
    environment steps / episodes of those runs, how many of those supervised steps fell in
    full-length episodes (`supervised_in_full_episodes`), and their IQM with its bootstrap
    interval (`supervised_iqm`, `supervised_iqm_ci95` as [low, high]; None below two successes)."""
    out = {}
    for a in _algos(runs):
        rs = [r for r in runs if r["algo"] == a]
        ok = [r for r in rs if r["success"]]
        m, s = _mean_std([r["supervised_steps"] for r in ok])
        em, _ = _mean_std([r["env_steps"] for r in ok])
        epm, _ = _mean_std([r["episodes"] for r in ok])
        full = [supervised_in_full_episodes(r) for r in ok]
        fm, _ = _mean_std(full) if None not in full else (None, None)
        sup = [r["supervised_steps"] for r in ok]
        ci = iqm_ci(sup)
        out[a] = {"success": len(ok), "n": len(rs), "supervised_mean": _round(m), "supervised_std": _round(s),
                  "env_steps_mean": _round(em), "episodes_mean": _round(epm),
                  "env_steps_max": max((r["env_steps"] for r in ok), default=None),
                  "supervised_in_full_episodes_mean": _round(fm),
                  "supervised_iqm": _round(iqm(sup)),
                  "supervised_iqm_ci95": None if ci is None else [_round(v) for v in ci]}
    return out


def welch_tests(runs: list[dict], key: str = "supervised_steps") -> list[dict]:
    """Welch's t-test (unequal variances) between every pair of algorithms on `key` of their
    successful runs, with `diff` = mean A - mean B and its 95% Welch interval; `None` where a side
    has fewer than two successes."""
    from reil.metrics.stats import welch_difference, welch_t_test

    algos = _algos(runs)
    sup = {a: [r[key] for r in runs if r["algo"] == a and r["success"]] for a in algos}
    out = []
    for a, b in itertools.combinations(algos, 2):
        d = welch_difference(sup[a], sup[b])
        out.append({"a": a, "b": b, "n_a": len(sup[a]), "n_b": len(sup[b]), **welch_t_test(sup[a], sup[b]),
                    "diff": _round(d["diff"]), "diff_ci95": None if d["ci"] is None else [_round(v) for v in d["ci"]]})
    return out


EVENTS = ("forced_takeovers", "asked_takeovers", "falls")  # per run, from `reil bench cartpole` (TaskBook)


def has_events(runs: list[dict]) -> bool:
    return bool(runs) and all(r.get("forced_takeovers") is not None for r in runs)


def events_summary(runs: list[dict]) -> dict:
    """Per algorithm: mean and std (ddof=1) of forced take-overs (the agent's mistakes), asked
    take-overs and falls over its successful runs."""
    out = {}
    for a in _algos(runs):
        ok = [r for r in runs if r["algo"] == a and r["success"]]
        out[a] = {}
        for k in EVENTS:
            m, sd = _mean_std([r[k] for r in ok])
            out[a][f"{k}_mean"], out[a][f"{k}_std"] = _round(m), _round(sd)
    return out


PHASES = ("early", "middle", "late")


def predictor_summary(runs: list[dict]) -> dict:
    """Per algorithm with a critic and per K: the take-over predictor's precision and recall
    (`reil.metrics.takeover`) over all its runs, in each run's first, middle and last third of
    1000-step bins (`PHASES`) and over the whole run."""
    from reil.metrics.takeover import precision_recall

    out = {}
    for a in _algos(runs):
        rs = [r for r in runs if r["algo"] == a and r.get("predictor")]
        if not rs:
            continue
        out[a] = {}
        for k in rs[0]["predictor"]:
            parts = {ph: [] for ph in PHASES}
            for r in rs:
                rows = r["predictor"][k]
                for ph, idx in zip(PHASES, np.array_split(np.arange(len(rows)), 3)):
                    parts[ph] += [rows[i] for i in idx]
            out[a][k] = {ph: precision_recall(parts[ph] or [[0, 0, 0, 0]]) for ph in PHASES}
            out[a][k]["all"] = precision_recall([row for r in rs for row in r["predictor"][k]])
    return out


def _welch_rows(runs: list[dict], key: str) -> list[str]:
    rows = ["| A | B | n A | n B | mean A - mean B [95% CI] | t | p |", "|---|---|---|---|---|---|---|"]
    for t in welch_tests(runs, key):
        ci = t.get("diff_ci95")
        diff = "-" if ci is None else f"{_fmt(t['diff'])} [{_fmt(ci[0])}, {_fmt(ci[1])}]"
        rows.append(f"| {LABELS.get(t['a'], t['a'])} | {LABELS.get(t['b'], t['b'])} | {t['n_a']} | {t['n_b']} "
                    f"| {diff} | {_fmt(t['t'], 3)} | {_fmt(t['p'], 4)} |")
    return rows


def _events_md(runs: list[dict]) -> list[str]:
    ev = events_summary(runs)
    lines = ["Take-overs and falls (mean (std) over successful runs): *forced*, the state left `D_good` (the agent's "
             "mistakes); *asked*, the agent asked before it (reil-ask); *falls*, the pole fell or the cart left the "
             "track (the supervisor could not recover).", "",
             "| algorithm | forced take-overs | asked take-overs | falls |", "|---|---|---|---|"]
    for a, v in ev.items():
        lines.append(f"| {LABELS.get(a, a)} | " + " | ".join(_fmt_ms(v[f'{k}_mean'], v[f'{k}_std']) for k in EVENTS)
                     + " |")
    if len(ev) > 1:
        for k, what in zip(EVENTS, ("forced take-overs", "asked take-overs", "falls")):
            lines += ["", f"Welch t-tests on {what} of successful runs (none where both sides are constant):", "",
                      *_welch_rows(runs, k)]
    pred = predictor_summary(runs)
    if pred:
        lines += ["", "The critic's take-over predictor (`reil.algorithms.takeover`): precision / recall of \"a "
                  "take-over or fall within K steps\" at every agent step, against what happened next in the same "
                  "episode, in each run's first, middle and last third:", "",
                  "| algorithm | K | early | middle | late | whole run (positives / agent steps) |",
                  "|---|---|---|---|---|---|"]
        pr = lambda d: f"{_fmt(d['precision'], 2)} / {_fmt(d['recall'], 2)}"  # noqa: E731
        for a, per_k in pred.items():
            for k, v in per_k.items():
                lines.append(f"| {LABELS.get(a, a)} | {k} | {pr(v['early'])} | {pr(v['middle'])} | {pr(v['late'])} "
                             f"| {pr(v['all'])} ({v['all']['positives']} / {v['all']['steps']}) |")
    return lines + [""]


def _protocol_note(meta: dict) -> list[str]:
    """A table made with another supervisor rule than SPEC 3's, another expert than the shipped
    one, or config overrides, says so at its top."""
    from reil.supervisors.cartpole import FIRST_EXPERT, SPEC_RULE, is_shipped_expert

    notes = []
    supervisor, expert = meta.get("supervisor"), meta.get("expert")
    if supervisor and supervisor != SPEC_RULE:
        notes.append(f"**Not the SPEC 3 protocol** (a diagnostic): the supervisor's `D_good` is the "
                     f"{supervisor['d_good']!r} set and it hands back inside `D_good` scaled by {supervisor['handback']}.")
    if not is_shipped_expert(expert):
        expert = expert or FIRST_EXPERT
        notes.append(f"**Not the shipped expert** (a diagnostic): the supervisor's expert is `{expert['path']}` "
                     f"(SHA-256 {expert['sha256'][:12]}...).")
    overrides = meta.get("overrides") or {}
    if overrides:
        notes.append("**Not the paper's learner settings** (a diagnostic): " +
                     ", ".join(f"`{k}={v}`" for k, v in sorted(overrides.items())) + ".")
    return [line for n in notes for line in (n, "")]


def _jobs_note(meta: dict) -> str:
    jobs = meta.get("jobs", 1)
    if jobs <= 1:
        return ""
    return f", up to {jobs} algorithms at a time (their own times add up to {meta.get('core_time_s')} s)"


def table_md(runs: list[dict], meta: dict) -> str:
    s, tests = summary(runs), welch_tests(runs)
    lines = ["# Simulated CartPole results (`reil bench cartpole`)", "",
             f"Command: `{meta.get('command', '')}`  ", f"Budget {meta.get('budget')} environment steps per run; "
             f"total wall time {meta.get('wall_time_s')} s{_jobs_note(meta)}.", "",
             *_protocol_note(meta),
             "Supervised steps, environment steps and episodes: mean (std, ddof=1) over successful runs. "
             "Paper: Table \"Simulated Cartpole Results\".", "",
             "| algorithm | supervised steps (ours) | supervised steps, IQM [95% CI] (ours) | success (ours) "
             "| supervised steps (paper) | success (paper) "
             f"| env steps, mean (ours) | episodes, mean (ours) | of the supervised steps: in {MAX_EPISODE_STEPS}-step episodes (ours) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for a, v in s.items():
        paper = PAPER.get(a)
        lines.append(f"| {LABELS.get(a, a)} | {_fmt_ms(v['supervised_mean'], v['supervised_std'])} "
                     f"| {_fmt_iqm(v['supervised_iqm'], v['supervised_iqm_ci95'])} | {v['success']}/{v['n']} "
                     f"| {_fmt_ms(*paper[:2]) if paper else '-'} | {f'{paper[2]}/{paper[3]}' if paper else '-'} "
                     f"| {_fmt(v['env_steps_mean'])} | {_fmt(v['episodes_mean'])} "
                     f"| {_fmt(v['supervised_in_full_episodes_mean'])} |")
    lines += ["", f"The last column: supervised steps spent in episodes that lasted all {MAX_EPISODE_STEPS} steps but "
              "were not a success (the supervisor took over on the way), mean over successful runs; the rest fell "
              "in shorter episodes.", "",
              "IQM: interquartile mean of the supervised steps of successful runs (`scipy.stats.trim_mean(x, 0.25)`), "
              f"{IQM_CONFIDENCE:.0%} percentile bootstrap confidence interval (`scipy.stats.bootstrap`, "
              f"{IQM_RESAMPLES:,} resamples, seed {IQM_SEED}).", ""]
    if has_events(runs):
        lines += _events_md(runs)
    if tests:
        lines += ["Welch t-tests (`scipy.stats.ttest_ind(equal_var=False)`) on supervised steps of successful runs:", "",
                  *_welch_rows(runs, "supervised_steps")]
    if has_events(runs):
        lines += ["", f"Figure `{MISTAKES_FIGURE_FILE}`: cumulative forced take-overs and supervised steps against "
                  "environment steps, median over each algorithm's runs with the interquartile band (a run that has "
                  "ended keeps its totals)."]
    lines += ["", f"Figure: `{FIGURE_FILE}`. Left: episode length against cumulative supervised steps, median over "
              "the seeds of each algorithm with the interquartile band (a run that has ended keeps its last episode "
              "length), a marker where each run succeeds, the paper's mean as a dashed line. Right: supervised steps "
              "to success of every run, failed runs apart, with our IQM and its CI beside the paper's mean and std.", ""]
    return "\n".join(lines)


def performance_curve(run: dict, n: int = MOVING_AVERAGE) -> tuple[np.ndarray, np.ndarray]:
    """One run's curve: cumulative supervised steps at each episode end, and the trailing moving
    average of episode length over the last `n` episodes (fewer at the start)."""
    lengths = np.asarray(run["episode_lengths"], float)
    x = np.cumsum(np.asarray(run["episode_supervised_steps"], float))
    c = np.cumsum(np.concatenate([[0.0], lengths]))
    k = np.arange(1, len(lengths) + 1)
    lo = np.maximum(k - n, 0)
    return x, (c[k] - c[lo]) / (k - lo)


def plot(path: Path, runs: list[dict]) -> None:
    """The figure `FIGURE_FILE` (`cartpole_figure`)."""
    cartpole_figure(path, runs)


MISTAKES_FIGURE_FILE = "mistakes.png"


def cumulative_at(run: dict, key: str, grid: np.ndarray) -> np.ndarray:
    """The run's per-episode `key` summed over the episodes that ended at or before each
    environment step in `grid`; a run that has ended keeps its total."""
    x = np.cumsum(np.asarray(run["episode_lengths"], float))
    y = np.concatenate([[0.0], np.cumsum(np.asarray(run[key], float))])
    return y[np.searchsorted(x, grid, side="right")]


def mistakes_figure(path: Path, runs: list[dict]) -> None:
    """Forced take-overs (the agent's mistakes) and supervised steps against environment steps:
    median over each algorithm's runs with the interquartile band."""
    plt = _pyplot()
    algos, top = _algos(runs), max(sum(r["episode_lengths"]) for r in runs)
    grid = np.linspace(0, top, 400)
    colours = _colours(algos)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for ax, key, label in zip(axes, ("episode_forced_takeovers", "episode_supervised_steps"),
                              ("forced take-overs (mistakes), cumulative", "supervised steps, cumulative")):
        for a in algos:
            ys = np.stack([cumulative_at(r, key, grid) for r in runs if r["algo"] == a])
            lo, mid, hi = np.percentile(ys, [25, 50, 75], axis=0)
            ax.plot(grid, mid, color=colours[a], label=f"{LABELS.get(a, a)} (median, n={len(ys)})")
            ax.fill_between(grid, lo, hi, color=colours[a], alpha=0.2, linewidth=0)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle("Mistakes and supervision against environment steps (interquartile bands)")
    _save(fig, path)


def write_all(out: Path, runs: list[dict], meta: dict) -> list[str]:
    """Write the three files (four with the take-over counts); returns their paths."""
    out = Path(out)
    results = {"meta": meta, "summary": summary(runs), "welch_tests": welch_tests(runs), "runs": runs}
    if has_events(runs):  # the take-over counts and the predictor's scores (issue #28's columns)
        results.update(events=events_summary(runs), welch_tests_forced=welch_tests(runs, "forced_takeovers"),
                       welch_tests_asked=welch_tests(runs, "asked_takeovers"),
                       welch_tests_falls=welch_tests(runs, "falls"), predictor=predictor_summary(runs))
    paths = [out / RESULTS_FILE, out / TABLE_FILE, out / FIGURE_FILE]
    # atomic: the files are rewritten after every algorithm of a multi-hour table, and a crash
    # during a rewrite must not take the finished algorithms with it
    atomic_write(paths[0], json.dumps(results, indent=1).encode())
    atomic_write(paths[1], table_md(runs, meta).encode())
    plot(paths[2], runs)
    if has_events(runs):
        paths.append(out / MISTAKES_FIGURE_FILE)
        mistakes_figure(paths[-1], runs)
    return [str(p) for p in paths]


def read_results(out: Path) -> dict | None:
    """The `results.json` in `out`, or None when there is none; a file that is not one gives a
    ValueError naming it."""
    path = Path(out) / RESULTS_FILE
    if not path.exists():
        return None
    try:
        res = json.loads(path.read_text())
        res["meta"]["per_algo"], res["runs"]  # noqa: B018 - the keys a resume needs
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path} is not a results file of `reil bench cartpole` ({type(e).__name__}: {e})") from e
    return res


def _round(v, nd: int = 3):
    return None if v is None else round(v, nd)


def _fmt(v, nd: int = 1) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _fmt_iqm(m, ci) -> str:
    if m is None:
        return "-"
    return f"{m:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]" if ci else f"{m:.1f}"


def _fmt_ms(m, s) -> str:
    if m is None:
        return "-"
    return f"{m:g} ({s:g})" if s is not None else f"{m:g}"


# ---------------------------------------------------------------------- figures
NAV_FIGURE_FILE = "episodes.png"
PAPER_COLOUR = "black"
FAILURE_COLOUR = "0.35"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    """Through the one atomic writer: a reader never sees half a PNG, a failed write leaves no
    temporary file."""
    from reil.data.atomic import replacing

    try:
        with replacing(Path(path)) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        _pyplot().close(fig)


def _colours(names) -> dict:
    return {a: f"C{i % 10}" for i, a in enumerate(names)}


# ---------------------------------------------------------------------- CartPole
def length_at(run: dict, grid: np.ndarray) -> np.ndarray:
    """Episode length of the last episode of `run` that ended at or before each cumulative
    supervised step count in `grid` (NaN before its first episode ends). A run that has ended
    keeps its last episode's length: for a successful run, the success length."""
    x = np.cumsum(np.asarray(run["episode_supervised_steps"], float))
    y = np.asarray(run["episode_lengths"], float)
    idx = np.searchsorted(x, grid, side="right") - 1  # side right: of episodes ending at one x, the last
    return np.where(idx >= 0, y[np.clip(idx, 0, None)], np.nan)


def quartile_curves(runs: list[dict], grid: np.ndarray) -> np.ndarray:
    """(3, len(grid)): 25th, 50th and 75th percentile over `runs` of `length_at`, NaN where no
    run has ended an episode yet."""
    ys = np.stack([length_at(r, grid) for r in runs])
    out = np.full((3, len(grid)), np.nan)
    some = ~np.all(np.isnan(ys), axis=0)
    out[:, some] = np.nanpercentile(ys[:, some], [25, 50, 75], axis=0)
    return out


def cartpole_figure(path: Path, runs: list[dict], paper: dict | None = None) -> None:
    """`runs` as in `results.json` (with per-episode lists); `paper`: algorithm -> (mean, std,
    successes, runs) of supervised steps, by default the paper's table (`PAPER`)."""
    plt = _pyplot()
    paper = PAPER if paper is None else paper
    algos = list(dict.fromkeys(r["algo"] for r in runs))
    colour = _colours(algos)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(14, 5.6), dpi=120, gridspec_kw={"width_ratios": [1.25, 1]})

    # x up to the last success (and the paper's means): beyond it only failed runs go on, and
    # those are counted on the right
    succ = [r["supervised_steps"] for r in runs if r["success"]]
    xmax = max(succ + [v[0] for a, v in paper.items() if a in algos] + [10], default=10) * 1.08
    grid = np.arange(0, int(xmax) + 2, dtype=float)
    top = max((r["episode_lengths"][-1] for r in runs if r["success"] and r.get("episode_lengths")),
              default=MAX_EPISODE_STEPS)
    for i, a in enumerate(algos):
        rs = [r for r in runs if r["algo"] == a and r.get("episode_lengths")]
        if not rs:
            continue
        q25, q50, q75 = quartile_curves(rs, grid)
        ax.fill_between(grid, q25, q75, color=colour[a], alpha=0.18, lw=0, step="post")
        ax.step(grid, q50, where="post", color=colour[a], lw=2,
                label=f"{LABELS.get(a, a)}: median of {len(rs)} runs")
        ok = [r["supervised_steps"] for r in rs if r["success"]]
        # one row of success markers per algorithm above the curves, where they would hide the medians
        ax.plot(ok, np.full(len(ok), top * (1.06 + 0.045 * i)), "|", color=colour[a], ms=9, mew=1.6, clip_on=False)
        if a in paper:
            ax.axvline(paper[a][0], color=colour[a], ls="--", lw=1.3)
    ax.set_xlim(0, xmax)
    ax.set_ylim(0, top * (1.06 + 0.045 * len(algos)))
    ax.axhline(top, color="0.6", lw=0.8, ls=":")
    ax.plot([], [], "|", color="0.3", ms=9, mew=1.6, label="a run succeeds (one row per algorithm)")
    ax.plot([], [], "--", color="0.3", lw=1.3, label="paper: mean supervised steps")
    ax.fill_between([], [], [], color="0.3", alpha=0.18, lw=0, label="interquartile range over runs")
    ax.set_xlabel("cumulative supervised steps")
    ax.set_ylabel("length of the last finished episode (environment steps)")
    ax.set_title("Episode length against supervision")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center right")

    for i, a in enumerate(algos):
        rs = [r for r in runs if r["algo"] == a]
        ok = np.array([r["supervised_steps"] for r in rs if r["success"]], float)
        failed = np.array([r["supervised_steps"] for r in rs if not r["success"]], float)
        if len(ok):
            bx.boxplot([ok], positions=[i], widths=0.32, showfliers=False, whis=(0, 100), manage_ticks=False,
                       medianprops={"color": colour[a], "lw": 2}, boxprops={"color": colour[a]},
                       whiskerprops={"color": colour[a]}, capprops={"color": colour[a]})
            jitter = np.random.default_rng(i).uniform(-0.11, 0.11, len(ok))
            bx.plot(i + jitter, ok, "o", color=colour[a], ms=4.5, alpha=0.75, mec="white", mew=0.5)
        if len(failed):
            jitter = np.random.default_rng(100 + i).uniform(-0.06, 0.06, len(failed))
            bx.plot(i + 0.02 + jitter, failed, "x", color=FAILURE_COLOUR, ms=8, mew=2, zorder=5)
        m, ci = iqm(ok), iqm_ci(ok)
        if m is not None:
            err = None if ci is None else [[m - ci[0]], [ci[1] - m]]
            bx.errorbar([i + 0.3], [m], yerr=err, fmt="D", color=colour[a], mec="black", ms=7, capsize=4, lw=1.8)
        if a in paper:
            pm, ps = paper[a][:2]
            bx.errorbar([i - 0.3], [pm], yerr=[[min(ps, pm - 1)], [ps]], fmt="s", color=PAPER_COLOUR, ms=6,
                        capsize=4, lw=1.5)
    bx.errorbar([], [], yerr=[], fmt="D", color="0.5", mec="black", ms=7, capsize=4,
                label=f"IQM, {IQM_CONFIDENCE:.0%} bootstrap CI")
    bx.errorbar([], [], yerr=[], fmt="s", color=PAPER_COLOUR, ms=6, capsize=4, label="paper: mean \u00b1 std")
    bx.plot([], [], "o", color="0.5", ms=4.5, label="one successful run")
    bx.plot([], [], "x", color=FAILURE_COLOUR, ms=8, mew=2, label="failed run (supervised steps, whole budget)")
    bx.set_xticks(range(len(algos)), [_tick(a, runs, paper) for a in algos], fontsize=8.5)
    bx.set_xlim(-0.6, len(algos) - 0.4)
    bx.set_yscale("log")
    bx.yaxis.set_major_formatter(plt.matplotlib.ticker.ScalarFormatter())
    bx.yaxis.set_minor_formatter(plt.matplotlib.ticker.FuncFormatter(_minor_label))
    bx.set_ylabel("supervised steps to success")
    bx.set_title("Supervised steps to success, one dot per run")
    bx.grid(alpha=0.3, axis="y", which="both")
    lo, hi = bx.get_ylim()
    bx.set_ylim(lo, hi * (hi / lo) ** 0.3)  # room for the legend above the runs
    bx.legend(fontsize=8, loc="upper center", ncol=2)

    n = sorted({sum(r["algo"] == a for r in runs) for a in algos})
    fig.suptitle(f"Simulated CartPole ({'/'.join(map(str, n))} seeds per algorithm)", fontsize=13)
    fig.text(0.5, 0.01, "Left: at each cumulative supervised step count, each run's latest finished episode; a run "
             "that has ended keeps its last length (a success: the success length, dotted). "
             f"Right: box = quartiles, whiskers = range of successful runs; IQM = interquartile mean "
             f"(scipy.stats.trim_mean 0.25) of successful runs, {IQM_CONFIDENCE:.0%} percentile bootstrap CI "
             f"(scipy.stats.bootstrap, {IQM_RESAMPLES:,} resamples).",
             ha="center", va="bottom", fontsize=8, wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    _save(fig, path)


def _tick(a: str, runs: list[dict], paper: dict) -> str:
    rs = [r for r in runs if r["algo"] == a]
    ok = sum(r["success"] for r in rs)
    p = paper.get(a)
    return f"{LABELS.get(a, a)}\n{ok}/{len(rs)} succeeded" + (f"\n(paper {p[2]}/{p[3]})" if p else "")


def _minor_label(v, _pos) -> str:
    """Minor ticks of a log axis labelled at 2, 3 and 5 times a power of ten, not at every one."""
    lead = v / 10 ** np.floor(np.log10(v))
    return f"{v:g}" if round(lead) in (2, 3, 5) and abs(lead - round(lead)) < 1e-6 else ""


# ---------------------------------------------------------------------- navigation
