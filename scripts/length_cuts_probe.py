#!/usr/bin/env python3
"""What cutting minibatches after their longest sequence saves (`SequenceLearner.length_buckets`):
seconds per TD3 block of the navigation learner at the CPU sizes, over a memory of 151-frame
slots (a 75-step demonstration, a 75-step episode, the bootstrap frame) whose sequences fill
only `--fill` frames each, once with `length_buckets=1` (whole slots) and once with `--buckets`.
Prints one JSON line per (algorithm, fill, buckets).

    python scripts/length_cuts_probe.py --fill 53,91 --buckets 8

`first_call_s` includes compiling the chunk for the cut length; `block_s` is the mean of
`--repeats` later chunks (one block each, `chunk_blocks=1`), after `block_until_ready`.
"""
import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp

from reil.algorithms.sequence import sequence_memory_init
from reil.interaction.nav_online import OBS_SHAPE, NavSettings, init_fn, make_learner

CPU_SIZES = dict(latent=16, tc_length=8, tc_filters=8, critic_hidden=16, batch_size=8, epochs_per_episode=10,
                 chunk_blocks=1, length_buckets=1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", default="reil,hg-dagger")
    p.add_argument("--fill", default="53,91", help="frames each stored sequence fills (demo + episode + 1)")
    p.add_argument("--buckets", type=int, default=8)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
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


if __name__ == "__main__":
    main()
