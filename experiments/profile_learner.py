#!/usr/bin/env python3
"""Where the CartPole learner's update time goes: per compiled operation, from XLA's CPU trace.

    python experiments/profile_learner.py [--calls 40] [--seeds 20]

Runs `Learner.train` (the paper's learner, 50 updates per call) under `jax.profiler` with
XLA's per-operation trace events on, and prints JSON: microseconds per update by kind of
operation (YNNPACK dot fusions, Eigen dots, elementwise loop fusions, copies) and the
operations that take the most time. Elementwise fusions whose output has the size of a
parameter leaf or of a flattened network are counted apart as the optimizer's (Adam, weight
decay, Polyak averaging of the targets). With `--seeds N` the update is `jax.vmap`ped over N
seeds, as `reil bench cartpole` runs it, and the figures are per update of all N. Tracing
adds about a microsecond to every operation, so the total is above an untraced run's; the
shares are what this is for.
"""
import argparse
import collections
import functools
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_enable_xprof_traceme=true").strip()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from reil.algorithms.config import make_config  # noqa: E402
from reil.algorithms.reil import Learner  # noqa: E402
from reil.data.buffer import buffer_init  # noqa: E402


def kind(name: str) -> str:
    if name.startswith("ynn"):
        return "dot (YNNPACK fusion)"
    if name.startswith("dot"):
        return "dot (Eigen)"
    if name.startswith(("copy", "while", "dynamic")):
        return "copy / loop control"
    return "elementwise fusion"


def matmul_gflops(lhs_shape, rhs_shape, calls: int = 200) -> float:
    """GFLOP/s of one jitted (batched) matmul of these shapes on this core: what the learner's
    small matmuls could reach at best."""
    x, w = jnp.ones(lhs_shape, jnp.float32), jnp.ones(rhs_shape, jnp.float32)
    f = jax.jit(jnp.matmul)
    f(x, w).block_until_ready()
    t0 = time.perf_counter()
    for _ in range(calls):
        r = f(x, w)
    r.block_until_ready()
    flops = 2 * x.size * w.shape[-1]
    return round(flops / ((time.perf_counter() - t0) / calls) / 1e9, 1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=40)
    p.add_argument("--top", type=int, default=12)
    p.add_argument("--seeds", type=int, default=1, help="vmap the update over this many seeds (bench cartpole's way)")
    a = p.parse_args(argv)
    if a.seeds < 1 or a.calls < 1:
        p.error("--seeds and --calls must be at least 1")
    per_call = 50
    learner = Learner(make_config("reil", "cartpole"), 4, 1)
    state = learner.init(jax.random.PRNGKey(0))
    buf = buffer_init(10_000, 4, 1)._replace(size=jnp.asarray(10_000, jnp.int32))
    keys = list(jax.random.split(jax.random.PRNGKey(1), a.calls))
    if a.seeds == 1:
        train = functools.partial(learner.train, n_updates=per_call)
        param_shapes = {x.shape for x in jax.tree.leaves((state.actor, state.critic))}
    else:
        state = jax.vmap(learner.init)(jax.random.split(jax.random.PRNGKey(0), a.seeds))
        buf = jax.tree.map(lambda x: jnp.broadcast_to(x, (a.seeds,) + x.shape), buf)
        keys = [jax.random.split(k, a.seeds) for k in keys]
        train = jax.jit(jax.vmap(lambda st, b, k: learner.train(st, b, k, per_call)))
        param_shapes = {x.shape for x in jax.tree.leaves((state.actor, state.critic))}
    lead = () if a.seeds == 1 else (a.seeds,)
    param_shapes |= {lead + (sum(x.size for x in jax.tree.leaves(net)) // a.seeds,) for net in (state.actor, state.critic)}
    state, _ = train(state, buf, keys[0])
    jax.block_until_ready(state)
    hlo = jax.jit(train).lower(state, buf, keys[0]).compile().as_text()
    t0 = time.perf_counter()
    for k in keys:  # untraced, for the absolute figure
        state, _ = train(state, buf, k)
    jax.block_until_ready(state)
    untraced = (time.perf_counter() - t0) / (a.calls * per_call)
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d, create_perfetto_trace=True)
        for k in keys:
            state, _ = train(state, buf, k)
        jax.block_until_ready(state)
        jax.profiler.stop_trace()
        trace = json.load(gzip.open(sorted(glob.glob(f"{d}/**/*.json.gz", recursive=True))[-1]))
    updates = a.calls * per_call
    blocks = updates // learner.config.policy_delay
    dur, count = collections.Counter(), collections.Counter()
    for e in trace["traceEvents"]:
        if e.get("ph") == "X":
            dur[e["name"]] += e["dur"]
            count[e["name"]] += 1
    # operations of the scan body run once per TD3 block (policy_delay critic steps + 1 actor step)
    ops = {n: v for n, v in dur.items() if count[n] % blocks == 0 and count[n] >= blocks and not n.startswith(("$", "end:"))
           and "Thunk" not in n and "Pjit" not in n and "Execute" not in n}
    def shape(n):
        m = re.search(r"%" + re.escape(n) + r" = f32\[([0-9,]*)\]", hlo)
        return tuple(int(v) for v in m.group(1).split(",") if v) if m else None

    def kind_of(n):
        k = kind(n)
        return "optimizer (elementwise over parameters)" if k == "elementwise fusion" and shape(n) in param_shapes else k

    by_kind = collections.Counter()
    n_kind = collections.Counter()
    for n, v in ops.items():
        by_kind[kind_of(n)] += v / updates
        n_kind[kind_of(n)] += count[n] / blocks

    def what(n):
        m = re.search(r"%" + re.escape(n) + r' = (\S+) .*?op_name="([^"]*)"', hlo)
        return f"{m.group(1)} {m.group(2).split('/')[-3:]}" if m else ""

    print(json.dumps({
        "seeds": a.seeds,
        "us_per_update_untraced": round(untraced * 1e6, 1),
        "us_per_seed_update_untraced": round(untraced * 1e6 / a.seeds, 1),
        "us_per_update_traced": round(sum(by_kind.values()), 1),
        "share": {k: round(v / sum(by_kind.values()), 3) for k, v in by_kind.most_common()},
        "by_kind_us_per_update": {k: round(v, 1) for k, v in by_kind.most_common()},
        "ops_per_block": {k: round(v, 1) for k, v in n_kind.items()},
        "top_ops_us_per_block": [{"op": n, "us": round(v / blocks, 2), "what": what(n)}
                                 for n, v in sorted(ops.items(), key=lambda x: -x[1])[:a.top]],
        "matmul_gflops": {"one 960x100 @ 100x100": matmul_gflops((960, 100), (100, 100)),
                          "20 x (24x100 @ 100x100), the bench's hidden layer": matmul_gflops((20, 24, 100), (20, 100, 100))},
        "jax": jax.__version__, "load_average_1min": round(os.getloadavg()[0], 2)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
