"""A run directory: everything needed to inspect a run and to continue it exactly.

    RUN_DIR/
      run.json          the resolved learner config and the run settings (task, seed, budget)
      metrics.jsonl     one JSON object per finished episode
      tb/               TensorBoard scalars (charts/*, losses/*, values/*)
      checkpoint.msgpack   learner state, optimiser states, replay memory, counters
      summary.json      written when the run ends (success, supervised steps, env steps, time)

The checkpoint is replaced atomically (write, fsync, rename) after each episode, so a crash or
a NaN leaves the last good one in place.
"""
from __future__ import annotations

import json
from pathlib import Path

import flax.serialization
import jax
import numpy as np

from reil.data.atomic import atomic_write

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

    # ----------------------------------------------------------------- creation / opening
    @classmethod
    def create(cls, path: str | Path, run: dict) -> "RunDir":
        path = Path(path)
        if path.exists() and any(path.iterdir()):
            raise RunDirError(f"run directory {path} already exists and is not empty (use --resume to continue it)")
        path.mkdir(parents=True, exist_ok=True)
        rd = cls(path)
        atomic_write(path / RUN_FILE, json.dumps(run, indent=2, sort_keys=True).encode())
        return rd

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
            return json.loads((self.path / RUN_FILE).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise RunDirError(f"corrupt {self.path / RUN_FILE}: {e}") from None

    # ----------------------------------------------------------------- metrics
    def append_metrics(self, row: dict) -> None:
        with open(self.path / METRICS_FILE, "a") as f:
            f.write(json.dumps(row, sort_keys=True) + "\n")
            f.flush()

    def read_metrics(self) -> list[dict]:
        p = self.path / METRICS_FILE
        if not p.exists():
            return []
        rows = []
        for line in p.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break  # a line cut by a crash: everything before it is good
        return rows

    def truncate_metrics(self, n_episodes: int) -> None:
        """Keep the first `n_episodes` rows (those the checkpoint covers) before resuming."""
        rows = self.read_metrics()[:n_episodes]
        atomic_write(self.path / METRICS_FILE, "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows).encode())

    def tensorboard(self, purge_step: int | None = None):
        """The run's TensorBoard writer; `purge_step` counts only when it is first opened."""
        if self._tb is None:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(str(self.path / "tb"), purge_step=purge_step, flush_secs=10)
        return self._tb

    def log_scalars(self, scalars: dict, step: int) -> None:
        tb = self.tensorboard()
        for k, v in scalars.items():
            tb.add_scalar(k, float(v), step)

    def close(self) -> None:
        if self._tb is not None:
            self._tb.flush()
            self._tb.close()
            self._tb = None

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
