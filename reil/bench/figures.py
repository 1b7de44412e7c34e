"""Figures of the benchmark tables, made to be looked at rather than read.

- `cartpole_figure`: `reil bench cartpole`'s `supervised_vs_performance.png`. Left, episode
  length against cumulative supervised steps (median over seeds, interquartile band, a marker
  where each run succeeds, the paper's mean supervised steps as a dashed line); right, every
  run's supervised steps to success beside our IQM with its bootstrap interval and the paper's
  mean and std.
- `nav_figure`: a navigation table's `episodes.png`. Per algorithm, supervised steps and
  episode length of every episode (success marked) beside the paper's values; an offline table
  shows its evaluation episodes, not the online episodes they were trained on.

Both are also a command, for files already written:

    python -m reil.bench.figures cartpole docs/results/cartpole
    python -m reil.bench.figures nav docs/results/nav/th-online-100 docs/results/nav/oa-offline-100
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from reil.bench import report

NAV_FIGURE_FILE = "episodes.png"
PAPER_COLOUR = "black"
FAILURE_COLOUR = "0.35"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    """Write through a temporary file: a reader never sees half a PNG."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp)
    _pyplot().close(fig)
    tmp.replace(path)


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
    successes, runs) of supervised steps, by default the paper's table (`report.PAPER`)."""
    plt = _pyplot()
    paper = report.PAPER if paper is None else paper
    algos = list(dict.fromkeys(r["algo"] for r in runs))
    colour = _colours(algos)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(14, 5.6), dpi=120, gridspec_kw={"width_ratios": [1.25, 1]})

    # x up to the last success (and the paper's means): beyond it only failed runs go on, and
    # those are counted on the right
    succ = [r["supervised_steps"] for r in runs if r["success"]]
    xmax = max(succ + [v[0] for a, v in paper.items() if a in algos] + [10], default=10) * 1.08
    grid = np.arange(0, int(xmax) + 2, dtype=float)
    top = max((r["episode_lengths"][-1] for r in runs if r["success"] and r.get("episode_lengths")),
              default=report.MAX_EPISODE_STEPS)
    for i, a in enumerate(algos):
        rs = [r for r in runs if r["algo"] == a and r.get("episode_lengths")]
        if not rs:
            continue
        q25, q50, q75 = quartile_curves(rs, grid)
        ax.fill_between(grid, q25, q75, color=colour[a], alpha=0.18, lw=0, step="post")
        ax.step(grid, q50, where="post", color=colour[a], lw=2,
                label=f"{report.LABELS.get(a, a)}: median of {len(rs)} runs")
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
        m, ci = report.iqm(ok), report.iqm_ci(ok)
        if m is not None:
            err = None if ci is None else [[m - ci[0]], [ci[1] - m]]
            bx.errorbar([i + 0.3], [m], yerr=err, fmt="D", color=colour[a], mec="black", ms=7, capsize=4, lw=1.8)
        if a in paper:
            pm, ps = paper[a][:2]
            bx.errorbar([i - 0.3], [pm], yerr=[[min(ps, pm - 1)], [ps]], fmt="s", color=PAPER_COLOUR, ms=6,
                        capsize=4, lw=1.5)
    bx.errorbar([], [], yerr=[], fmt="D", color="0.5", mec="black", ms=7, capsize=4,
                label=f"IQM, {report.IQM_CONFIDENCE:.0%} bootstrap CI")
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
             f"(scipy.stats.trim_mean 0.25) of successful runs, {report.IQM_CONFIDENCE:.0%} percentile bootstrap CI "
             f"(scipy.stats.bootstrap, {report.IQM_RESAMPLES:,} resamples).",
             ha="center", va="bottom", fontsize=8, wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    _save(fig, path)


def _tick(a: str, runs: list[dict], paper: dict) -> str:
    rs = [r for r in runs if r["algo"] == a]
    ok = sum(r["success"] for r in rs)
    p = paper.get(a)
    return f"{report.LABELS.get(a, a)}\n{ok}/{len(rs)} succeeded" + (f"\n(paper {p[2]}/{p[3]})" if p else "")


def _minor_label(v, _pos) -> str:
    """Minor ticks of a log axis labelled at 2, 3 and 5 times a power of ten, not at every one."""
    lead = v / 10 ** np.floor(np.log10(v))
    return f"{v:g}" if round(lead) in (2, 3, 5) and abs(lead - round(lead)) < 1e-6 else ""


# ---------------------------------------------------------------------- navigation
def nav_figure(result: dict, path: Path) -> Path:
    """`result`: a navigation `results.json` (`reil bench nav`). Rows plotted: the table's own
    mode, so an offline table shows its evaluation episodes. One column per algorithm; top,
    supervised steps per episode, bottom, episode length; the paper's values (SPEC 4,
    `reil.bench.nav.PAPER`) as dashed lines, its std of steps/ep as a band. Returns the path;
    `path` may be the results directory (then `NAV_FIGURE_FILE` in it)."""
    from reil.bench.nav import LABELS, MOVING_AVERAGE, PAPER, moving_average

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
              plt.Line2D([], [], color=PAPER_COLOUR, ls="--", lw=1.4, label="paper (SPEC 4; band: its std)")]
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


def nav_figure_for(dir_: Path) -> Path:
    """`nav_figure` of the `results.json` in `dir_`, written beside it."""
    dir_ = Path(dir_)
    return nav_figure(json.loads((dir_ / report.RESULTS_FILE).read_text()), dir_ / NAV_FIGURE_FILE)


def cartpole_figure_for(dir_: Path) -> Path:
    """`cartpole_figure` of the `results.json` in `dir_`, written beside it (only the PNG: the
    table and summary stay as they are)."""
    dir_ = Path(dir_)
    res = json.loads((dir_ / report.RESULTS_FILE).read_text())
    cartpole_figure(dir_ / report.FIGURE_FILE, res["runs"])
    return dir_ / report.FIGURE_FILE


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m reil.bench.figures", description=__doc__.split("\n\n")[0])
    p.add_argument("kind", choices=("cartpole", "nav"))
    p.add_argument("dirs", nargs="+", metavar="DIR", help="directories holding a results.json")
    args = p.parse_args(argv)
    make = cartpole_figure_for if args.kind == "cartpole" else nav_figure_for
    for d in args.dirs:
        print(make(Path(d)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
