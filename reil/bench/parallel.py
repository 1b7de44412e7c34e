"""Run independent benchmark jobs in worker processes, each pinned to its own core.

The learner's tiny kernels are single-threaded work: one process per core, pinned, is how
they run fastest on a small CPU (`reil bench throughput`: unpinned, XLA's threads hand each
kernel across the cores and an update takes about 20% longer). So a multi-algorithm table uses
the machine's cores by running whole jobs side by side, never by splitting one job's seeds,
which stay vectorised in one process and give the same numbers as a single-process run.

This module imports nothing heavy: a spawned worker loads it, pins itself, and only then
imports JAX through the job's function (pinning before XLA starts its threads).
"""
from __future__ import annotations

import multiprocessing
import os
import queue
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Iterator

_messages = None  # the worker's end of the progress queue


def _init(slots, messages) -> None:
    global _messages
    _messages = messages
    if slots is not None:
        os.sched_setaffinity(0, {slots.get()})


def _report(*msg) -> None:
    _messages.put(msg)


def _call(fn: Callable, item: Any):
    return fn(item, _report)


def run_pinned(fn: Callable, items: list, jobs: int, progress: Callable | None = None
               ) -> Iterator[tuple[Any, Any]]:
    """Yield `(item, fn(item, report))` as each job finishes, or `(item, exception)` for a job
    that raised; at most `jobs` at once, in the order of `items` (put the longest first).

    `fn` must be a module-level function (it is pickled into spawned workers); it may call
    `report(*msg)`, and every message reaches `progress(*msg)` in this process. Workers are
    pinned to distinct cores of this process's affinity set when there are enough of them.
    Ctrl-C (or any error here) terminates the workers: their unfinished jobs are lost, the
    finished ones have been yielded already.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    ctx = multiprocessing.get_context("spawn")  # JAX is not fork-safe
    n = min(jobs, len(items))
    if n == 0:
        return
    cores = sorted(os.sched_getaffinity(0))
    slots = None
    if n <= len(cores):
        slots = ctx.Queue()
        for c in cores[-n:]:  # the last cores first, as `reil bench throughput` pins
            slots.put(c)
    messages = ctx.Queue()
    ex = ProcessPoolExecutor(n, mp_context=ctx, initializer=_init, initargs=(slots, messages))
    try:
        futures = {ex.submit(_call, fn, item): i for i, item in enumerate(items)}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            _drain(messages, progress)
            for f in sorted(done, key=futures.get):
                e = f.exception()
                yield items[futures[f]], (e if e is not None else f.result())
        _drain(messages, progress)
    except BaseException:
        workers = list(getattr(ex, "_processes", {}).values())  # no public way to stop running jobs
        for p in workers:
            p.terminate()
        for p in workers:
            p.join()
        ex.shutdown(wait=True, cancel_futures=True)  # returns at once: its workers are gone
        raise
    finally:
        for q in (messages, slots):
            if q is not None:
                q.close()
    ex.shutdown(wait=True)


def _drain(messages, progress) -> None:
    while True:
        try:
            msg = messages.get_nowait()
        except queue.Empty:
            return
        if progress is not None:
            progress(*msg)
