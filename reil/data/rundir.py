"""A run directory: everything needed to inspect a run and to continue it exactly.

    RUN_DIR/
      run.json          the resolved learner config and the run settings (task, seed, budget), and
                        the machine it was started on (`reil.data.machine`)
      metrics.jsonl     one JSON object per finished episode
      tb/               TensorBoard scalars (charts/*, losses/*, values/*), `reil.data.events`
      checkpoint.msgpack   learner state, optimiser states, replay memory, counters
      summary.json      written when the run ends (success, supervised steps, env steps, time)

Every file is written through `reil.data.atomic`: run.json, the checkpoint and summary.json are
replaced atomically (write, fsync, rename), so a crash, a full disk or a NaN leaves the last good
one in place; metrics rows are appended one whole line at a time, and TensorBoard scalars are
written unbuffered. Per episode (or per chunk of the CartPole engine) a producer appends the
rows and scalars, then flushes, then checkpoints, so whatever a kill interrupts, the files hold
everything the checkpoint covers and perhaps some rows and scalars beyond it. A resume calls
`reconcile(counters)` (every producer: `reil.interaction.train.open_learner`, the CartPole
engine's `_Book`, `reil.protocols.nav.NavRun`, teleop / record sessions through `open_learner`),
which drops exactly what lies beyond the checkpoint: metrics rows, scalars of later steps, and
dataset episodes recorded after it (`reil.data.dataset.DatasetWriter.keep_episodes`).
"""
from __future__ import annotations

import json
from pathlib import Path

import flax.serialization
import jax
import numpy as np

from reil.data import machine
from reil.data.atomic import TMP_SUFFIX, append_line, atomic_write, make_dir

RUN_FILE = "run.json"
METRICS_FILE = "metrics.jsonl"
CHECKPOINT_FILE = "checkpoint.msgpack"
SUMMARY_FILE = "summary.json"


class RunDirError(ValueError):
    """A missing, foreign or corrupt run directory."""


class RunDir:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._tb = None
        self.created = False  # made by this process's `create`

    # ----------------------------------------------------------------- creation / opening
    @classmethod
    def create(cls, path: str | Path, run: dict) -> "RunDir":
        path = Path(path)
        if path.exists() and any(path.iterdir()):
            raise RunDirError(f"run directory {path} already exists and is not empty (use --resume to continue it)")
        created = not path.exists()
        # the folders this call makes (`runs/` of a first run too), so `discard_new` leaves none behind
        made = [d for d in (path, *path.parents) if not d.exists()]
        make_dir(path)
        rd = cls(path)
        rd.created = created
        rd._made = made
        # a seed's run is the same on one machine, not across machines: the record tells which
        run = {"machine": machine.describe(), **run}
        atomic_write(path / RUN_FILE, json.dumps(run, indent=2, sort_keys=True).encode())
        return rd

    def discard_new(self) -> None:
        """Remove a directory `create` just made (nothing but run.json in it): the command that
        made it failed before its first episode (e.g. `reil record` with a bad dataset)."""
        if not self.created or {p.name for p in self.path.iterdir()} - {RUN_FILE}:
            return
        (self.path / RUN_FILE).unlink(missing_ok=True)
        for d in getattr(self, "_made", [self.path]):
            try:
                d.rmdir()  # only while empty: another run may have been written beside it meanwhile
            except OSError:
                break

    @classmethod
    def open(cls, path: str | Path) -> "RunDir":
        path = Path(path)
        if not path.is_dir():
            raise RunDirError(f"run directory not found: {path}")
        if not (path / RUN_FILE).exists():
            raise RunDirError(f"{path} is not a reil run directory (no {RUN_FILE})")
        rd = cls(path)
        rd.run  # parse now: a corrupt file is reported here
        return rd

    @property
    def run(self) -> dict:
        try:
            run = json.loads((self.path / RUN_FILE).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise RunDirError(f"corrupt {self.path / RUN_FILE}: {e}") from None
        check_run_record(run, self.path / RUN_FILE)
        return run

    # ----------------------------------------------------------------- metrics
    def append_metrics(self, row: dict) -> None:
        append_line(self.path / METRICS_FILE, json.dumps(row, sort_keys=True))

    def read_metrics(self) -> list[dict]:
        """The rows. A last line cut by a crash (no newline at its end) is left out; a damaged line
        anywhere else is a `RunDirError` naming the file and line, never a silent truncation."""
        p = self.path / METRICS_FILE
        if not p.exists():
            return []
        text = p.read_bytes().decode("utf-8", errors="replace")
        lines = text.split("\n")
        partial = lines.pop()  # "" when the file ends with a newline
        rows = []
        for i, line in enumerate(lines, 1):
            try:
                row = json.loads(line)
                if not isinstance(row, dict):
                    raise ValueError("not a JSON object")
            except ValueError as e:
                raise RunDirError(f"{p} line {i}: damaged row ({e}); the run's rows after it cannot be trusted "
                                  f"either: repair or remove the line") from None
            rows.append(row)
        if partial.strip():  # a line cut by a kill during its write: everything before it is good
            try:
                row = json.loads(partial)
                if isinstance(row, dict):
                    rows.append(row)  # complete but for its newline
            except ValueError:
                pass
        return rows

    def truncate_metrics(self, n_episodes: int) -> None:
        """Keep the first `n_episodes` rows (those the checkpoint covers) before resuming."""
        p = self.path / METRICS_FILE
        rows = self.read_metrics()
        if not p.exists() or (len(rows) <= n_episodes and p.read_bytes().endswith(b"\n")):
            return  # nothing beyond the checkpoint, and no partial line: leave the file as it is
        atomic_write(p, "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows[:n_episodes]).encode())

    def reconcile(self, counters: dict | None, dataset=None, next_seed: int | None = None) -> None:
        """Before a resume: drop what lies beyond the checkpoint whose `counters` are given (None:
        no checkpoint yet, so everything). Metrics rows past `counters["episodes"]`, TensorBoard
        events past `counters["env_steps"]` (every producer logs an episode at the run's env-step
        count after it), the dataset episodes after `counters["dataset"]` (the count the checkpoint
        recorded, `DatasetWriter.keep_episodes`; `next_seed`: the reset seed of the run's next
        episode, which such an episode has), and temporary files a kill left behind."""
        from reil.data.events import keep_steps_upto

        n = int(counters["episodes"]) if counters else 0
        self.truncate_metrics(n)
        keep_steps_upto(self.path / "tb", int(counters["env_steps"]) if counters else -1)
        for p in self.path.glob("*" + TMP_SUFFIX):
            p.unlink(missing_ok=True)
        if dataset is not None:
            dataset.keep_episodes((counters or {}).get("dataset"), next_seed=next_seed)

    def tensorboard(self):
        """The run's TensorBoard scalar writer (`reil.data.events.ScalarWriter`)."""
        if self._tb is None:
            from reil.data.events import ScalarWriter

            self._tb = ScalarWriter(self.path / "tb")
        return self._tb

    def log_scalars(self, scalars: dict, step: int) -> None:
        self.tensorboard().add_scalars(scalars, step)

    def flush(self) -> None:
        """Make the scalars logged so far durable (before the checkpoint that covers them)."""
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        if self._tb is not None:
            tb, self._tb = self._tb, None
            tb.close()

    # ----------------------------------------------------------------- checkpoint
    @property
    def checkpoint_path(self) -> Path:
        return self.path / CHECKPOINT_FILE

    def save_checkpoint(self, tree, counters: dict) -> None:
        payload = {"tree": flax.serialization.to_state_dict(jax.device_get(tree)),
                   "counters": json.dumps(counters, sort_keys=True)}
        atomic_write(self.checkpoint_path, flax.serialization.msgpack_serialize(payload))

    def _payload(self) -> dict:
        """The checkpoint decoded: `{"tree": state dict, "counters": dict}`. A file that does not
        decode is a corrupt checkpoint (one `RunDirError` line, not a msgpack traceback)."""
        p = self.checkpoint_path
        if not p.exists():
            raise RunDirError(f"no checkpoint in {self.path} (the run stopped before its first episode ended)")
        try:
            payload = flax.serialization.msgpack_restore(p.read_bytes())
            return {"tree": payload["tree"], "counters": json.loads(payload["counters"])}
        except Exception as e:  # noqa: BLE001 - any decoding failure means a corrupt checkpoint
            raise self._corrupt(e) from None

    def _corrupt(self, e: Exception) -> RunDirError:
        return RunDirError(f"corrupt checkpoint {self.checkpoint_path}: {type(e).__name__}: {e}")

    def load_checkpoint(self, template):
        """Returns `(tree, counters)`; `template` gives the tree's structure (e.g. fresh state)."""
        payload = self._payload()
        try:
            tree = flax.serialization.from_state_dict(template, payload["tree"])
            jax.tree.map(lambda t, x: _check_shape(t, x), template, tree)
        except RunDirError:
            raise
        except Exception as e:  # noqa: BLE001 - a tree of another structure is a corrupt checkpoint too
            raise self._corrupt(e) from None
        return jax.tree.map(np.asarray, tree), payload["counters"]

    def load_counters(self) -> dict:
        """The checkpoint's counters alone (`{}` before the first checkpoint)."""
        return self._payload()["counters"] if self.checkpoint_path.exists() else {}

    def write_summary(self, summary: dict) -> None:
        atomic_write(self.path / SUMMARY_FILE, json.dumps(summary, indent=2, sort_keys=True).encode())


def _check_shape(t, x):
    if np.shape(t) != np.shape(x):
        raise RunDirError(f"checkpoint does not match this configuration (array of shape {np.shape(x)}, expected {np.shape(t)})")
    return x


# What every run.json holds, whichever command wrote it (the CartPole engine, the Python loop,
# `reil.ReIL`, navigation, teleop, record, offline): read before any of it is used, so a file that
# is not a run record is one line, not a KeyError deep in a resume.
RUN_FIELDS = {"task": str, "algo": str, "seed": int, "config": dict}


def check_run_record(run, where) -> None:
    if not isinstance(run, dict):
        raise RunDirError(f"{where} is not a reil run record (a JSON object), got a {type(run).__name__}")
    missing = [k for k in RUN_FIELDS if k not in run]
    if missing:
        raise RunDirError(f"{where} is not a reil run record: no {', '.join(missing)}")
    bad = [k for k, t in RUN_FIELDS.items() if not isinstance(run[k], t) or isinstance(run[k], bool)]
    if bad:
        raise RunDirError(f"{where}: {', '.join(f'{k} is a {type(run[k]).__name__}' for k in bad)}, not a "
                          + ", ".join(RUN_FIELDS[k].__name__ for k in bad))
