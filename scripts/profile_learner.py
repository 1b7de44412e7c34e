#!/usr/bin/env python3
"""Where the CartPole learner's update time goes: per compiled operation, from XLA's CPU trace.

    python scripts/profile_learner.py [--calls 40]

Runs `Learner.train` (the paper's learner, 50 updates per call) under `jax.profiler` with
XLA's per-operation trace events on, and prints JSON: microseconds per update by kind of
operation (YNNPACK dot fusions, Eigen dots, elementwise loop fusions, copies) and the
operations that take the most time. Tracing adds about a microsecond to every operation, so
the total is above `reil bench throughput`'s; the shares are what this is for.
"""
import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile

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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=40)
    p.add_argument("--top", type=int, default=12)
    a = p.parse_args(argv)
    per_call = 50
    learner = Learner(make_config("reil", "cartpole"), 4, 1)
    state = learner.init(jax.random.PRNGKey(0))
    buf = buffer_init(10_000, 4, 1)._replace(size=jnp.asarray(10_000, jnp.int32))
    keys = list(jax.random.split(jax.random.PRNGKey(1), a.calls))
    state, _ = learner.train(state, buf, keys[0], per_call)
    jax.block_until_ready(state)
    hlo = learner.train.lower(learner, state, buf, keys[0], per_call).compile().as_text()
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d, create_perfetto_trace=True)
        for k in keys:
            state, _ = learner.train(state, buf, k, per_call)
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
    by_kind = collections.Counter()
    n_kind = collections.Counter()
    for n, v in ops.items():
        by_kind[kind(n)] += v / updates
        n_kind[kind(n)] += count[n] / blocks

    def what(n):
        m = re.search(r"%" + re.escape(n) + r' = (\S+) .*?op_name="([^"]*)"', hlo)
        return f"{m.group(1)} {m.group(2).split('/')[-3:]}" if m else ""

    print(json.dumps({
        "us_per_update_traced": round(sum(by_kind.values()), 1),
        "by_kind_us_per_update": {k: round(v, 1) for k, v in by_kind.most_common()},
        "ops_per_block": {k: round(v, 1) for k, v in n_kind.items()},
        "top_ops_us_per_block": [{"op": n, "us": round(v / blocks, 2), "what": what(n)}
                                 for n, v in sorted(ops.items(), key=lambda x: -x[1])[:a.top]],
        "jax": jax.__version__, "load_average_1min": round(os.getloadavg()[0], 2)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
