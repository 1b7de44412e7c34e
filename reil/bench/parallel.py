"""Benchmark tasks on Ray (`reil bench cartpole|nav --ray [ADDRESS]`, `--jobs N`).

`run_tasks(fn, items, ...)` runs `fn(item, report)` for every item as a Ray task, one CPU each:
on a local Ray started here with `workers` worker slots (`ray.init(address="local",
num_cpus=workers)`), or on the cluster at `address` (`ray start --head` on one machine, `ray
start --address HOST:PORT` on the others). It yields `(item, result)` as each task finishes, or
`(item, exception)` for a task that raised or whose worker died: one failure does not cost the
other tasks. `report(*msg)` inside a task reaches `on_message(*msg)` here, in order (a Ray queue
actor carries the messages; a task's messages are all delivered before its result), so the driver
shows progress and writes the checkpoints a task sends, wherever the task ran: no shared file
system is needed for the messages. Ctrl-C (or any error here) cancels the tasks still running.

Ray is imported only here, inside the call, so that `reil --help` stays quick; without it the
error is one line naming the extra that installs it.
"""
from __future__ import annotations

import os
import warnings
from typing import Any, Callable, Iterator

from reil.errors import UserError

INSTALL_HINT = "pip install 'reil[ray]'"


def import_ray():
    try:
        import ray
    except ImportError:
        raise UserError(f"--ray and --jobs N need Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


def local_workers() -> int:
    """The default size of a local Ray: the cores this process may use."""
    return len(os.sched_getaffinity(0))


def run_tasks(fn: Callable, items: list, *, address: str | None = None, workers: int | None = None,
              on_message: Callable | None = None) -> Iterator[tuple[Any, Any]]:
    """Yield `(item, fn(item, report))` as each Ray task finishes (see the module docstring).

    `fn` must be a module-level function of an importable module (Ray pickles it by reference);
    `address`: a Ray cluster (`HOST:PORT`, `auto`, `ray://HOST:10001`) or None for a local Ray of
    `workers` slots (default: `local_workers()`). A Ray already initialised in this process is
    used as it is.
    """
    if not items:
        return
    ray = import_ray()
    import logging

    from ray.util.queue import Empty, Queue

    started = not ray.is_initialized()
    if started:
        with warnings.catch_warnings():
            # Ray starts its processes with fork + exec, which JAX's fork warning does not tell apart
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            if address is None:
                # "local": a new Ray of this size even where RAY_ADDRESS names a running cluster
                ray.init(address="local", num_cpus=workers or local_workers(), include_dashboard=False,
                         logging_level=logging.WARNING)
            else:
                ray.init(address=address, logging_level=logging.WARNING)
    messages = None
    pending: list = []
    try:
        messages = Queue(actor_options={"num_cpus": 0})
        # no retry: a task's own checkpoints make a rerun (`--resume`) cheap, and a retry would
        # repeat a failure that is the task's own (a NaN loss) at full cost
        task = ray.remote(num_cpus=1, max_retries=0)(_call)
        refs = {task.remote(fn, item, messages): item for item in items}
        pending = list(refs)

        def drain() -> None:
            while True:
                try:
                    msg = messages.get_nowait()
                except Empty:
                    return
                if on_message is not None:
                    on_message(*msg)

        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            if ready and pending:  # others may be ready too: take them in this round
                more, pending = ray.wait(pending, num_returns=len(pending), timeout=0)
                ready += more
            drain()  # a finished task's messages (its last checkpoint) before its result
            for ref in ready:
                try:
                    result = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - a task's failure is yielded, the others go on
                    result = getattr(e, "cause", None) or e  # RayTaskError wraps the task's own exception
                yield refs[ref], result
    except BaseException:
        for ref in pending:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - already finished or gone
                pass
        raise
    finally:
        if messages is not None:
            try:
                messages.shutdown()
            except Exception:  # noqa: BLE001 - the cluster may be gone already
                pass
        if started:
            ray.shutdown()


def _call(fn: Callable, item: Any, messages):
    return fn(item, lambda *msg: messages.put(msg))
