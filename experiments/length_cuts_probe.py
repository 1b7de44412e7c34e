#!/usr/bin/env python3
"""What cutting minibatches after their longest sequence saves (`SequenceLearner.length_buckets`):
seconds per TD3 block of the navigation learner at the CPU sizes, over a memory of 151-frame
slots (a 75-step demonstration, a 75-step episode, the bootstrap frame) whose sequences fill
only `--fill` frames each, once with `length_buckets=1` (whole slots) and once with `--buckets`.
Prints one JSON line per (algorithm, fill, buckets).

    python experiments/length_cuts_probe.py --fill 53,91 --buckets 8

`first_call_s` includes compiling the chunk for the cut length; `block_s` is the mean of
`--repeats` later chunks (one block each, `chunk_blocks=1`), after `block_until_ready`.

With `--memory-from RUN_DIR` (a finished run kept by `reil bench nav`) the memory is that run's
real one, so the cuts follow its real episode lengths: the same `--repeats` chunk keys go to
both learners in turn (so both see the same machine load), and the JSON line gives the mean
block time of each, the cut lengths drawn, and the seconds spent compiling them:

    python experiments/length_cuts_probe.py --memory-from /work/nav-runs/oa-reil/runs/reil-s0 --repeats 40
"""
import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from reil.algorithms.sequence import sequence_memory_init
from reil.data.rundir import RunDir
from reil.protocols.nav import OBS_SHAPE, NavSettings, init_fn, make_learner, run_online

CPU_SIZES = dict(latent=16, tc_length=8, tc_filters=8, critic_hidden=16, batch_size=8, epochs_per_episode=10,
                 chunk_blocks=1, length_buckets=1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", default="reil,hg-dagger")
    p.add_argument("--fill", default="53,91", help="frames each stored sequence fills (demo + episode + 1)")
    p.add_argument("--buckets", type=int, default=8)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--memory-from", type=Path, help="a finished run directory kept by reil bench nav")
    args = p.parse_args()
    if args.memory_from:
        return from_run(args.memory_from, args.buckets, args.repeats)
    settings = NavSettings(**CPU_SIZES)
    slots = settings.seq_len
    for algo in args.algos.split(","):
        whole = make_learner(algo, settings)
        state = init_fn(whole)(jax.random.PRNGKey(0))
        empty = sequence_memory_init(20, slots, OBS_SHAPE, 2, obs_dtype=jnp.uint8)
        for fill in (int(f) for f in args.fill.split(",")):
            ep = (fill - 1) // 2
            data = empty.data._replace(ep_len=jnp.full((20,), ep, jnp.int32),
                                       demo_len=jnp.full((20,), fill - 1 - ep, jnp.int32))
            memory = empty._replace(data=data, size=jnp.asarray(20, jnp.int32))
            for learner in (whole, dataclasses.replace(whole, length_buckets=args.buckets)):
                t0 = time.perf_counter()
                st, _ = learner.train_chunk(state, memory, jax.random.PRNGKey(1))
                jax.block_until_ready(st.actor)
                first = time.perf_counter() - t0
                t0 = time.perf_counter()
                for i in range(args.repeats):
                    st, _ = learner.train_chunk(st, memory, jax.random.PRNGKey(i))
                    jax.block_until_ready(st.actor)
                print(json.dumps({"algo": algo, "slots": slots, "fill": fill, "length_buckets": learner.length_buckets,
                                  "cut": learner.plan_chunk(memory, jax.random.PRNGKey(1))[1]
                                  if learner.length_buckets > 1 else slots,
                                  "first_call_s": round(first, 1),
                                  "block_s": round((time.perf_counter() - t0) / args.repeats, 3)}), flush=True)


def from_run(run_dir: Path, buckets: int, repeats: int) -> None:
    run = RunDir.open(run_dir).run
    settings = NavSettings(**run["nav"]["settings"])
    kept = run_online(run["algo"], run["task"].split(","), run["nav"]["episodes"], run["seed"], settings,
                      run_dir=run_dir)
    if kept.restored < run["nav"]["episodes"]:
        raise SystemExit(f"{run_dir} is not finished ({kept.restored} of {run['nav']['episodes']} episodes)")
    memory = kept.memory
    whole = dataclasses.replace(kept.learner, length_buckets=1)
    cut = dataclasses.replace(kept.learner, length_buckets=buckets)
    slots = int(memory.data.f_demo.shape[1])
    times = {1: [], buckets: []}
    compile_s, cuts = 0.0, []
    st = {1: kept.state, buckets: kept.state}
    # compile the whole-slot chunk once, outside the timing
    jax.block_until_ready(whole.train_chunk(kept.state, memory, jax.random.PRNGKey(0))[0].actor)
    for i in range(repeats):
        k = jax.random.PRNGKey(1000 + i)
        for learner in (whole, cut):
            n = learner.length_buckets
            new = False
            if n > 1:
                c = learner.plan_chunk(memory, k)[1]
                new = c not in cuts
                cuts.append(c)
            t0 = time.perf_counter()
            st[n], _ = learner.train_chunk(st[n], memory, k)
            jax.block_until_ready(st[n].actor)
            if new:  # this call compiled its cut length: counted as compile time (one block included)
                compile_s += time.perf_counter() - t0
            else:
                times[n].append(time.perf_counter() - t0)
    print(json.dumps({"run_dir": str(run_dir), "algo": run["algo"], "task": run["task"], "episodes": int(memory.size),
                      "slots": slots, "length_buckets": buckets, "repeats": repeats,
                      "block_s_whole": round(sum(times[1]) / len(times[1]), 3),
                      "block_s_cut": round(sum(times[buckets]) / max(len(times[buckets]), 1), 3),
                      "cuts_drawn": {c: cuts.count(c) for c in sorted(set(cuts))},
                      "compile_s_cut": round(compile_s, 1)}), flush=True)


if __name__ == "__main__":
    main()
