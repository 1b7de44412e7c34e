"""Learner and online-loop throughput against the PyTorch eager reference, measured side by side.

`learner_updates_per_s`: the paper's CartPole learner (hidden 100, batch 24), 50 updates per
compiled call, as `reil train` runs it. `loop_env_steps_per_s`: the whole online loop
(environment, expert supervisor, acting policy, storing, 50 updates per step), single seed.
The reference is `shared/reference/torch_td3_reference.py`, run in a subprocess in the same
invocation, so the ratio compares the two on the same machine at the same moment. The whole
comparison runs `--repeats` times, interleaved, and each side counts its best repeat (and the
reference its best thread setting); every repeat's figures are in `repeats`.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from reil.data import machine
from reil.errors import UserError


def add_arguments(p) -> None:
    p.add_argument("--updates", type=int, default=5000, help="learner updates to time")
    p.add_argument("--loop-steps", type=int, default=1000, help="online-loop environment steps to time")
    p.add_argument("--reference", default=None, help="path of torch_td3_reference.py (default: ../shared/reference/)")
    p.add_argument("--no-reference", action="store_true", help="skip the PyTorch reference")
    p.add_argument("--repeats", type=int, default=3,
                   help="times the whole comparison is repeated, interleaved; each side counts its best (timeit's min)")


def find_reference(explicit: str | None) -> Path | None:
    candidates = [explicit] if explicit else []
    here = Path(__file__).resolve()
    candidates += [str(p / "shared" / "reference" / "torch_td3_reference.py") for p in here.parents]
    candidates += [str(Path.cwd().parent / "shared" / "reference" / "torch_td3_reference.py")]
    for c in candidates:
        if c and Path(c).exists():
            return Path(c)
    return None


def bench_learner(updates: int, hidden: int = 100, batch: int = 24) -> dict:
    import jax

    from reil.algorithms.config import make_config
    from reil.algorithms.reil import Learner
    from reil.data.buffer import Batch, ReplayBuffer, buffer_init

    config = make_config("reil", "cartpole", hidden=(hidden, hidden), batch_size=batch)
    learner = Learner(config, 4, 1)
    state = learner.init(jax.random.PRNGKey(0))
    n = 10_000
    rng = np.random.default_rng(0)
    buf = buffer_init(n, 4, 1)
    data = Batch(obs=rng.standard_normal((n, 4)), action=rng.uniform(-1, 1, (n, 1)), r_task=np.ones(n),
                 next_obs=rng.standard_normal((n, 4)), terminated=(rng.random(n) < 0.02) * 1.0,
                 f_demo=(rng.random(n) < 0.2) * 1.0, f_demo_next=(rng.random(n) < 0.2) * 1.0)
    buf = ReplayBuffer(jax.tree.map(lambda x: jax.numpy.asarray(x, jax.numpy.float32), data),
                       *(jax.numpy.asarray(v, jax.numpy.int32) for v in (n, 0)), buf.demo_idx,
                       jax.numpy.asarray(0, jax.numpy.int32), jax.numpy.asarray(0, jax.numpy.int32))
    per_call = config.updates_per_step
    calls = max(updates // per_call, 1)
    state, _ = learner.train(state, buf, jax.random.PRNGKey(1), per_call)
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    for i in range(calls):
        state, _ = learner.train(state, buf, jax.random.PRNGKey(i), per_call)
    jax.block_until_ready(state)
    dt = time.perf_counter() - t0
    return {"learner_updates_per_s": calls * per_call / dt, "learner_us_per_update": dt / (calls * per_call) * 1e6}


def bench_loop(steps: int) -> dict:
    import jax

    import gymnasium as gym

    from reil.algorithms.config import make_config
    from reil.interaction.loop import run_episode
    from reil.interaction.online import OnlineLearner
    from reil.interaction.train import make_learner
    from reil.supervisors.cartpole import DGoodSupervisor

    env = gym.make("reil/ContinuousCartPole-v0")
    config = make_config("reil", "cartpole")
    online = OnlineLearner(make_learner(config, env), 0)
    sup = DGoodSupervisor()
    rng = np.random.default_rng(0)
    # warm-up: compile every path (acting, storing, updating)
    run_episode(env, online.policy, sup, seed=0, noise=rng, noise_std=0.2, max_steps=100, on_step=online.observe)
    jax.block_until_ready(online.state)
    done, t0, ep = 0, time.perf_counter(), 1
    while done < steps:
        e = run_episode(env, online.policy, sup, seed=ep, noise=rng, noise_std=0.2, max_steps=steps - done,
                        on_step=online.observe)
        done += len(e)
        ep += 1
    jax.block_until_ready(online.state)
    dt = time.perf_counter() - t0
    return {"loop_env_steps_per_s": done / dt, "loop_updates_per_env_step": config.updates_per_step,
            "loop_realtime_factor": done / dt * 0.02}


def one_core() -> int:
    """The core a pinned measurement runs on: the last one this process may use."""
    return max(os.sched_getaffinity(0))


def _python(core: int | None, program: str) -> list[str]:
    """`python -c PROGRAM`, first pinned to `core` where given: `sched_setaffinity` before
    anything starts a thread, so every thread the process makes later (XLA's or PyTorch's
    pools) inherits the one core."""
    pin = "" if core is None else f"import os; os.sched_setaffinity(0, {{{core}}}); "
    return [sys.executable, "-c", pin + program]


def _json_of(cmd: list[str], env: dict | None = None, timeout: float = 900) -> dict:
    """The JSON object on the last stdout line of `cmd`, or `{"error": ...}`."""
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=True, env=env).stdout
        return json.loads(out.strip().splitlines()[-1])
    except (subprocess.SubprocessError, json.JSONDecodeError, IndexError, OSError) as e:
        return {"error": f"{type(e).__name__}: {str(e)[-300:]}"}


def bench_reference(path: Path, updates: int, threads: int | None = None, core: int | None = None) -> dict:
    run_script = "import runpy, sys; sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"
    cmd = _python(core, run_script) + [str(path), "--hidden", "100", "--batch", "24", "--updates", str(updates)]
    env = dict(os.environ)
    if threads is not None:
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(threads)
    return {**_json_of(cmd, env), "threads_env": threads, "pinned_core": core}


def best_reference(path: Path, updates: int, core: int) -> dict:
    """The reference at its default thread count, on one thread, and on one thread pinned to
    one core (as our pinned figures); the fastest counts.

    PyTorch's thread pool can spin badly on a loaded 2-core machine (seen: 12 updates/s with
    two threads vs about 400 otherwise), which would inflate our ratio; taking its best keeps
    the comparison conservative.
    """
    runs = [bench_reference(path, updates), bench_reference(path, updates, threads=1),
            bench_reference(path, updates, threads=1, core=core)]
    ok = [r for r in runs if "updates_per_s" in r]
    best = max(ok, key=lambda r: r["updates_per_s"]) if ok else runs[0]
    return {**best, "runs": runs}


def bench_pinned(updates: int, loop_steps: int, core: int) -> dict:
    """`bench_learner` and `bench_loop` in a child process pinned to one core. The learner and
    the loop are single-threaded work; on a 2-core machine XLA's worker threads otherwise hand
    each small kernel across cores (measured: about 155 us per update pinned, 185-225 us and
    noisier unpinned, same code)."""
    return _json_of(_python(core, "import json; from reil.bench import throughput as t; "
                                  f"print(json.dumps({{**t.bench_learner({updates}), **t.bench_loop({loop_steps})}}))"),
                    timeout=1800)


def run(args) -> dict:
    if args.updates < 1 or args.loop_steps < 1 or args.repeats < 1:
        raise UserError("--updates, --loop-steps and --repeats must be >= 1")
    # other work on the machine slows both sides alike: its load is part of the record
    out = {"bench": "throughput", "machine": {**machine.describe(), "load_average_1min": round(os.getloadavg()[0], 2)}}
    core = one_core()
    ref = None if args.no_reference else find_reference(args.reference)
    # Both sides are measured `repeats` times, interleaved, and each counts its best: a burst of
    # other work on this shared machine then costs a repeat, not the comparison (one-shot runs
    # on a quiet machine gave 8.9x-10.2x for the same code).
    repeats = []
    for _ in range(args.repeats):
        rep = {"unpinned": {**bench_learner(args.updates), **bench_loop(args.loop_steps)},
               "pinned_one_core": {**bench_pinned(args.updates, args.loop_steps, core), "core": core}}
        if ref is not None:
            rep["reference"] = best_reference(ref, min(args.updates, 3000), core)
        repeats.append(rep)

    def best(side: str) -> dict:
        return {k: max(r[side].get(k, 0.0) for r in repeats) for k in ("learner_updates_per_s", "loop_env_steps_per_s")}

    out["unpinned"], out["pinned_one_core"] = best("unpinned"), {**best("pinned_one_core"), "core": core}
    # the headline figures are the better of the two ways to run (the reference gets the same)
    for k in out["unpinned"]:
        out[k] = max(out["unpinned"][k], out["pinned_one_core"][k])
    out["learner_us_per_update"] = 1e6 / out["learner_updates_per_s"]
    out["loop_updates_per_env_step"] = repeats[0]["unpinned"]["loop_updates_per_env_step"]
    out["loop_realtime_factor"] = out["loop_env_steps_per_s"] * 0.02
    out["repeats"] = repeats
    if ref is None:
        out["reference"] = "not available" if not args.no_reference else "skipped"
        return out
    refs = [r["reference"] for r in repeats if "updates_per_s" in r["reference"]]
    if not refs:
        out["reference"] = repeats[-1]["reference"]
        return out
    r = max(refs, key=lambda x: x["updates_per_s"])
    out["reference"] = {k: v for k, v in r.items() if k != "runs"}
    out["reference_updates_per_s"] = r["updates_per_s"]
    out["learner_speedup_vs_reference"] = out["learner_updates_per_s"] / r["updates_per_s"]
    out["learner_speedup_vs_reference_unpinned"] = out["unpinned"]["learner_updates_per_s"] / r["updates_per_s"]
    # the literal command: the reference at its default threads, not pinned
    default = [x for rr in refs for x in rr["runs"] if x.get("threads_env") is None and x.get("pinned_core") is None
               and "updates_per_s" in x]
    if default:
        out["reference_default_updates_per_s"] = max(x["updates_per_s"] for x in default)
        out["learner_speedup_vs_reference_default"] = out["learner_updates_per_s"] / out["reference_default_updates_per_s"]
    return out
