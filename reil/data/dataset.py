"""Interaction datasets in Minari's on-disk format, appended one episode at a time.

A dataset written here opens with plain `minari.load_dataset(ID)` (Minari 0.5, HDF5 storage):

    $MINARI_DATASETS_PATH/ID/data/          (default root ~/.minari/datasets)
      metadata.json      Minari metadata (`author`, `algorithm_name`, `description`,
                         `requirements`, ...), plus "reil": {"format", "task", "env_id",
                         "info_fields", "sources"}
      main_data.hdf5     episode_0, episode_1, ... each with observations (T+1), actions (T),
                         rewards, terminations, truncations (T) and infos/ (T+1); its attrs
                         (Minari's episode metadata) hold `seed` and `source`

Provenance: every episode names its `source`, an index into `reil.sources`, each a `Source`:
who wrote it (`author`: given, else $REIL_AUTHOR, else git's user.name, else the login name),
who supervised (`supervisor_kind`: "person", "expert" with the checkpoint's SHA-256, "python"
with the supervisor's class, "none"), the learner's `algorithm` (None: a zero agent) and
`seed`, the `reil_version`, and a `description`. A dataset appended by several sessions (another
person, another algorithm) lists each once. Minari's own `author` / `algorithm_name` /
`description` summarise them (docs/datasets.md).

Ids are always Minari's `(namespace/)name-vN`: a dataset named by a path gets its folder's name,
made a valid name, with `-v0` unless it ends in a version (`MinariDataset.spec` parses the id).

`infos` follow Minari's convention that `infos[t]` belongs to `observations[t]`:
  f_demo[t]        who controls at s_t (1 supervisor, 0 agent); f_demo[T] = f_demo_next of the last step
  agent_action[t]  the agent's proposal at s_t, on every step (NaN at t = T)
  label[t]         the supervisor's desired action at s_t (NaN where none, and at t = T)
  f_s[t]           the supervisor's task-end signal on reaching s_t (f_s[0] = 0)
  asked[t]         1 where the take-over starting at s_t was the agent's ask (reil-ask), else 0
                   (asked[0] = 0); a dataset written before this field reads as never asked
so step t's `f_demo_next` is `f_demo[t+1]`, its `f_s` is `f_s[t+1]` and its `asked` is `asked[t+1]`.

Crash safety: each episode is written into a copy of the HDF5 file which then replaces the
original (`reil.data.atomic.replacing`: fsync, rename; a failed write removes the copy), and
metadata.json is replaced the same way afterwards. A `kill -9` therefore loses at most the
episode being written; if it lands between the two renames the file holds one episode more
than the metadata, which Minari ignores and `DatasetWriter` repairs on the next append.
A learner run that records (`reil record`, `reil teleop`) appends an episode, then checkpoints
the count (`link`); a resume keeps that many (`keep_episodes`), so an episode appended just
before a kill is recorded again, not twice. The copy makes an append cost O(dataset size): fine for the
datasets of this project (a 3000-step CartPole episode is ~150 kB, a navigation episode ~300 kB).
"""
from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from reil.data.atomic import atomic_write, make_dir, replacing

FORMAT = "reil-iil-v1"
MAIN_FILE = "main_data.hdf5"
METADATA_FILE = "metadata.json"
INFO_FIELDS = ("f_demo", "agent_action", "label", "f_s")  # required of a reil dataset
OPTIONAL_INFO_FIELDS = ("asked",)  # written always, read when there (older datasets lack them)
WRITTEN_INFO_FIELDS = INFO_FIELDS + OPTIONAL_INFO_FIELDS
# Minari's own id grammar (minari.dataset.minari_dataset.DATASET_ID_RE), version required
_ID_RE = re.compile(r"^(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?-v\d+$")
SUPERVISOR_KINDS = ("person", "expert", "python", "none")


class DatasetError(ValueError):
    """A missing, foreign, corrupt or mismatching dataset (reported as one line)."""


@dataclass(frozen=True)
class DatasetLocation:
    dataset_id: str
    data_path: Path  # the folder holding metadata.json and main_data.hdf5


def dataset_id_for(name: str) -> str:
    """A valid Minari id from a folder name: characters outside `[-_A-Za-z0-9]` become `_`, and
    `-v0` is added unless it ends in `-vN`."""
    base = re.sub(r"[^-\w]", "_", name, flags=re.ASCII).strip("-") or "dataset"
    return base if re.fullmatch(r"[-_\w]+?-v\d+", base) else f"{base}-v0"


def locate(spec: str | os.PathLike) -> DatasetLocation:
    """A Minari dataset id (`reil/cartpole-teleop-v0`, under MINARI_DATASETS_PATH) or a path.

    A path is anything absolute, starting with `.` or `~`, or not shaped like an id; it may
    name the dataset folder or its `data/` folder. Its id is `dataset_id_for` its folder's name.
    """
    s = str(spec)
    if not s:
        raise DatasetError("empty dataset name")
    if _ID_RE.match(s) and not s.startswith((".", "/", "~")):
        from minari.storage.datasets_root_dir import get_dataset_path

        return DatasetLocation(s, Path(get_dataset_path(s)) / "data")
    p = Path(s).expanduser()
    if p.name == "data" and (p / METADATA_FILE).exists():
        return DatasetLocation(dataset_id_for(p.parent.name), p)
    return DatasetLocation(dataset_id_for(p.name), p / "data")


# --------------------------------------------------------------------------- provenance
def default_author() -> str:
    """$REIL_AUTHOR, else git's `user.name`, else the login name."""
    name = os.environ.get("REIL_AUTHOR", "").strip()
    if name:
        return name
    import subprocess

    try:
        out = subprocess.run(["git", "config", "user.name"], capture_output=True, text=True, timeout=5)
        if out.returncode == 0 and out.stdout.strip():
            return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    import getpass

    try:
        return getpass.getuser()
    except Exception:  # noqa: BLE001 - no login name (some containers): still a dataset
        return "unknown"


@dataclass(frozen=True)
class Source:
    """Who and what produced a dataset's episodes (one entry of `metadata["reil"]["sources"]`)."""

    author: str
    supervisor_kind: str
    """"person", "expert" (a policy checkpoint), "python" (a supervisor written in Python), "none"."""
    supervisor_id: str
    """The person's name, "sha256:<hex>" of the expert's checkpoint, or the supervisor's class."""
    algorithm: str | None
    """The learner whose agent acted (`--algo`); None: no learner (a zero agent)."""
    seed: int | None
    reil_version: str
    description: str

    def __post_init__(self):
        if self.supervisor_kind not in SUPERVISOR_KINDS:
            raise ValueError(f"supervisor kind must be one of {', '.join(SUPERVISOR_KINDS)}, got {self.supervisor_kind!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def _class_names(obj) -> set[str]:
    return {f"{c.__module__}.{c.__qualname__}" for c in type(obj).__mro__}


def describe_supervisor(supervisor, author: str) -> tuple[str, str]:
    """(kind, id) of a supervisor, for its dataset's provenance. A supervisor may say itself, with
    `provenance() -> (kind, id)`. Otherwise: a person (`HumanSupervisor`) is `author`; a
    supervisor driving with a checkpointed policy (`DGoodSupervisor`'s `ExpertPolicy`) is "expert"
    with the SHA-256 of the checkpoint's content (the hash `reil train`'s run.json records: the
    file is that content, `reil.models.policy.save_policy`); anything else is "python" with its
    class. The supervisors sit above this layer, so they are named by strings, not imported."""
    own = getattr(supervisor, "provenance", None)
    if callable(own):
        kind, ident = own()
        return str(kind), str(ident)
    if supervisor is None:
        return "none", ""
    names = _class_names(supervisor)
    if "reil.supervisors.human.HumanSupervisor" in names:
        return "person", author
    params = getattr(getattr(supervisor, "policy", None), "params", None)
    if "reil.supervisors.cartpole.DGoodSupervisor" in names and params is not None:
        import hashlib

        import flax.serialization
        import jax

        blob = flax.serialization.msgpack_serialize(jax.device_get(params))
        return "expert", f"sha256:{hashlib.sha256(blob).hexdigest()}"
    c = type(supervisor)
    return "python", f"{c.__module__}.{c.__qualname__}"


def read_metadata(loc: DatasetLocation) -> dict:
    p = loc.data_path / METADATA_FILE
    if not p.exists():
        raise DatasetError(f"dataset {loc.dataset_id!r} not found (no {p})")
    try:
        meta = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"corrupt dataset metadata {p}: {e}") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"corrupt dataset metadata {p}: not a JSON object")
    return meta


def _check_reil(loc: DatasetLocation, meta: dict) -> dict:
    r = meta.get("reil")
    if not isinstance(r, dict) or r.get("format") != FORMAT:
        raise DatasetError(f"{loc.data_path} is not a reil interaction dataset (no f_demo/agent_action "
                           f"infos; record one with `reil record` or `reil teleop`)")
    if meta.get("data_format", "hdf5") != "hdf5":
        raise DatasetError(f"dataset {loc.dataset_id!r} uses storage {meta.get('data_format')!r}; only hdf5 is supported")
    return r


class DatasetWriter:
    """Appends finished episodes; the dataset is complete and loadable after every append."""

    def __init__(self, loc: DatasetLocation, meta: dict, obs_space, action_space, *, author: str | None = None,
                 description: str = ""):
        self.loc = loc
        self.meta = meta
        self.observation_space = obs_space
        self.action_space = action_space
        self.author = author or default_author()
        self.description = description
        self.source: Source | None = None
        """The provenance of the episodes appended next (`begin_source`)."""

    # ----------------------------------------------------------------- creation / opening
    @classmethod
    def open(cls, spec, env, task: str, *, description: str = "", append: bool = True,
             author: str | None = None) -> "DatasetWriter":
        """Create the dataset for `env`, or (append=True) continue an existing one of the same task.
        `author` (default `default_author()`) and `description` go into the provenance of the
        episodes this writer appends (`begin_source`)."""
        import h5py
        from minari import __version__ as minari_version
        from minari.serialization import deserialize_space, serialize_space

        loc = locate(spec)
        obs_space, act_space = env.observation_space, env.action_space
        if (loc.data_path / METADATA_FILE).exists():
            if not append:
                raise DatasetError(f"dataset {loc.dataset_id!r} already exists at {loc.data_path}")
            meta = read_metadata(loc)
            r = _check_reil(loc, meta)
            if r.get("task") != task:
                raise DatasetError(f"dataset {loc.dataset_id!r} holds task {r.get('task')!r}, not {task!r}")
            try:
                same = (deserialize_space(meta["observation_space"]) == obs_space
                        and deserialize_space(meta["action_space"]) == act_space)
            except Exception as e:  # noqa: BLE001 - any decoding failure is a corrupt dataset
                raise DatasetError(f"corrupt dataset metadata in {loc.data_path}: {type(e).__name__}: {e}") from None
            if not same:
                raise DatasetError(f"dataset {loc.dataset_id!r} has other observation/action spaces than {env.spec.id}")
            w = cls(loc, meta, obs_space, act_space, author=author, description=description)
            w._repair()
            return w
        make_dir(loc.data_path)
        env_spec = getattr(env, "spec", None)
        meta = {
            "dataset_id": loc.dataset_id, "minari_version": minari_version, "data_format": "hdf5",
            # raw arrays: navigation frames are 30x40 and JPEG would alter what the agent saw
            "jpeg_encoding": False,
            "observation_space": serialize_space(obs_space), "action_space": serialize_space(act_space),
            "total_episodes": 0, "total_steps": 0, "dataset_size": 0.0,
            "algorithm_name": "reil interaction loop", "description": description or f"reil {task} interaction data",
            "author": [], "requirements": ["reil"],  # the `reil/...` environments are reil's
            "reil": {"format": FORMAT, "task": task, "env_id": env_spec.id if env_spec is not None else None,
                     "info_fields": list(WRITTEN_INFO_FIELDS), "sources": []},
        }
        if env_spec is not None:
            try:
                meta["env_spec"] = env_spec.to_json()
            except (TypeError, ValueError):  # pragma: no cover - unserialisable kwargs
                pass
        with replacing(loc.data_path / MAIN_FILE) as tmp, h5py.File(tmp, "w", track_order=True):
            pass
        w = cls(loc, meta, obs_space, act_space, author=author, description=description)
        w._write_metadata()
        return w

    def begin_source(self, supervisor=None, *, algorithm: str | None, seed: int | None,
                     description: str | None = None) -> Source:
        """The provenance of the episodes appended from now on: this writer's author, the
        supervisor (`describe_supervisor`), the learner's algorithm (None: a zero agent) and seed,
        this reil, and a description (default: the writer's, else one made of these)."""
        import reil

        kind, ident = describe_supervisor(supervisor, self.author)
        task = self.meta.get("reil", {}).get("task")
        who = "no named supervisor" if kind == "none" else f"{kind} supervisor {ident}"
        auto = (f"{task}: {who} correcting {'the ' + algorithm + ' agent' if algorithm else 'a zero agent'}"
                f"{'' if seed is None else f' (seed {seed})'}, recorded by {self.author}")
        self.source = Source(author=self.author, supervisor_kind=kind, supervisor_id=ident, algorithm=algorithm,
                             seed=None if seed is None else int(seed), reil_version=reil.__version__,
                             description=description or self.description or auto)
        return self.source

    def _source_index(self, source: Source) -> int:
        """The index of `source` in the metadata's sources (added, with Minari's summary fields, if new)."""
        r = self.meta.setdefault("reil", {})
        sources = r.setdefault("sources", [])
        d = source.to_dict()
        if d in sources:
            return sources.index(d)
        sources.append(d)
        self.meta["author"] = sorted({s["author"] for s in sources})
        self.meta["algorithm_name"] = "reil interaction loop: " + "; ".join(dict.fromkeys(
            f"{s['algorithm'] or 'no learner'} ({s['supervisor_kind']} supervisor)" for s in sources))
        if not self.description and self.meta.get("description", "").startswith(f"reil {r.get('task')} interaction data"):
            self.meta["description"] = f"reil {r.get('task')} interaction data: " + " | ".join(
                dict.fromkeys(s["description"] for s in sources))
        return len(sources) - 1

    @property
    def main_file(self) -> Path:
        return self.loc.data_path / MAIN_FILE

    @property
    def total_episodes(self) -> int:
        return int(self.meta["total_episodes"])

    def _write_metadata(self) -> None:
        atomic_write(self.loc.data_path / METADATA_FILE, json.dumps(self.meta).encode())

    def _repair(self) -> None:
        """Make the metadata match the file (a crash between the two renames of an append)."""
        import h5py

        try:
            with h5py.File(self.main_file, "r") as f:
                n = len([k for k in f.keys() if k.startswith("episode_")])
                steps = sum(int(f[f"episode_{i}"].attrs["total_steps"]) for i in range(n))
        except Exception as e:  # noqa: BLE001
            raise DatasetError(f"corrupt dataset file {self.main_file}: {type(e).__name__}: {e}") from None
        # a dataset made before ids were checked may hold one Minari cannot parse (a path's name)
        bad_id = not _ID_RE.match(str(self.meta.get("dataset_id", "")))
        if n != self.meta.get("total_episodes") or steps != self.meta.get("total_steps") or bad_id:
            self.meta.update(total_episodes=n, total_steps=steps)
            if bad_id:
                self.meta["dataset_id"] = self.loc.dataset_id
            self._write_metadata()

    # ----------------------------------------------------------------- appending
    def append_episode(self, steps: Sequence, seed: int | None = None, *, truncate_last: bool = True,
                       source: Source | None = None, infos: dict | None = None) -> int:
        """Write one episode (the `Step`s of `reil.interaction.loop`); returns its index.

        An episode whose last step is neither terminated nor truncated was cut (stopped by the
        person, by a step limit such as `--max-steps`, by a robot's operator): it is stored as
        truncated at its last step, as Minari's episodes end (`truncate_last=False` keeps the
        flags as given). `source`: its provenance (default: `begin_source`'s, else an unknown
        supervisor). `infos`: more step infos beside `INFO_FIELDS`, name -> array of T+1 rows
        (a session's own, e.g. `predicted_steps_to_takeover`: its caller writes them in every episode)."""
        import h5py

        if not steps:
            raise ValueError("an episode needs at least one step")
        extra = {k: np.asarray(v) for k, v in (infos or {}).items()}
        for k, v in extra.items():
            if k in WRITTEN_INFO_FIELDS or v.ndim == 0 or v.shape[0] != len(steps) + 1:
                raise ValueError(f"info {k!r}: a field beside {', '.join(WRITTEN_INFO_FIELDS)} with {len(steps) + 1} rows")
        source = source or self.source or self.begin_source(None, algorithm=None, seed=None)
        ep = episode_arrays(steps, self.action_space.shape)
        if truncate_last and not (ep["terminations"][-1] or ep["truncations"][-1]):
            ep["truncations"][-1] = True
        src = self._source_index(source)
        idx = self.total_episodes
        with replacing(self.main_file) as tmp:
            shutil.copyfile(self.main_file, tmp)
            with h5py.File(tmp, "a", track_order=True) as f:
                g = f.create_group(f"episode_{idx}")
                g.attrs["id"] = idx
                if seed is not None:
                    g.attrs["seed"] = int(seed)
                g.attrs["total_steps"] = len(steps)
                g.attrs["source"] = src
                for k in ("observations", "actions", "rewards", "terminations", "truncations"):
                    g.create_dataset(k, data=ep[k])
                group = g.create_group("infos")
                for k in WRITTEN_INFO_FIELDS:
                    group.create_dataset(k, data=ep["infos"][k])
                for k, v in extra.items():
                    group.create_dataset(k, data=v)
        self.meta["total_episodes"] = idx + 1
        self.meta["total_steps"] = int(self.meta["total_steps"]) + len(steps)
        self.meta["dataset_size"] = round(self.main_file.stat().st_size / 1e6, 3)
        self._write_metadata()
        return idx


    # ----------------------------------------------------------------- a learner run's resume
    def link(self) -> dict:
        """What a learner run's checkpoint records of this dataset after an append."""
        return {"path": str(self.loc.data_path.resolve()), "episodes": self.total_episodes}

    def keep_episodes(self, link: dict | None, *, next_seed: int | None = None) -> None:
        """A resume of the run whose checkpoint recorded `link`: remove the episode it appended
        after that checkpoint (a kill between the append and the checkpoint), so that the resumed
        run records it once. Nothing to do for another dataset or none recorded; an episode that
        is not that run's next one (its reset seed is not `next_seed`), several episodes more or
        fewer episodes than recorded are refused, never deleted."""
        import h5py

        if not link or link.get("path") != str(self.loc.data_path.resolve()):
            return
        n, have = int(link["episodes"]), self.total_episodes
        if have == n:
            return
        name = f"dataset {self.loc.dataset_id!r} ({self.loc.data_path})"
        if have < n:
            raise DatasetError(f"{name} holds {have} episodes, fewer than the {n} its run's checkpoint recorded")
        with h5py.File(self.main_file, "r") as f:
            seeds = [f[f"episode_{i}"].attrs.get("seed") for i in range(n, have)]
        if have > n + 1 or (next_seed is not None and seeds[0] is not None and int(seeds[0]) != next_seed):
            raise DatasetError(f"{name} holds {have - n} episodes more than its run's checkpoint recorded ({n}), "
                               f"and not the one the run was recording when it stopped; resume with another dataset")
        self._truncate(n)

    def _truncate(self, n: int) -> None:
        """Keep episodes 0..n-1 (metadata first: a file with an episode more is what Minari reads)."""
        import h5py

        with h5py.File(self.main_file, "r") as f:
            steps = sum(int(f[f"episode_{i}"].attrs["total_steps"]) for i in range(n))
        self.meta.update(total_episodes=n, total_steps=steps)
        self._write_metadata()
        with replacing(self.main_file) as tmp:
            with h5py.File(self.main_file, "r") as src, h5py.File(tmp, "w", track_order=True) as dst:
                for k, v in src.attrs.items():
                    dst.attrs[k] = v
                for i in range(n):
                    src.copy(src[f"episode_{i}"], dst, name=f"episode_{i}")
        self.meta["dataset_size"] = round(self.main_file.stat().st_size / 1e6, 3)
        self._write_metadata()


def episode_arrays(steps: Sequence, act_shape: tuple) -> dict:
    """The Minari arrays of one episode (see the module docstring for the info layout)."""
    nan = np.full(act_shape, np.nan, np.float32)
    obs = np.stack([np.asarray(s.obs) for s in steps] + [np.asarray(steps[-1].next_obs)])
    agent = np.stack([np.asarray(s.agent_action, np.float32).reshape(act_shape) for s in steps] + [nan])
    label = np.stack([nan if s.label is None else np.asarray(s.label, np.float32).reshape(act_shape) for s in steps] + [nan])
    f_demo = np.array([s.f_demo for s in steps] + [steps[-1].f_demo_next], np.int8)
    f_s = np.array([0] + [int(s.f_s) for s in steps], np.int8)
    asked = np.array([0] + [int(s.asked) for s in steps], np.int8)
    return {
        "observations": obs,
        "actions": np.stack([np.asarray(s.action, np.float32).reshape(act_shape) for s in steps]),
        "rewards": np.array([s.r_task for s in steps], np.float64),
        "terminations": np.array([s.terminated for s in steps], bool),
        "truncations": np.array([s.truncated for s in steps], bool),
        "infos": {"f_demo": f_demo, "agent_action": agent, "label": label, "f_s": f_s, "asked": asked},
    }


# --------------------------------------------------------------------------- reading
@dataclass
class Transitions:
    """All steps of a dataset as flat arrays (one row per step), ready for the replay memory."""

    obs: np.ndarray
    action: np.ndarray
    r_task: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    f_demo: np.ndarray
    f_demo_next: np.ndarray
    f_s: np.ndarray
    agent_action: np.ndarray
    label: np.ndarray
    episodes: int
    meta: dict
    intervention: bool = True
    """False: a plain Minari dataset without reil's step infos, read as all-supervisor rows
    (`f_demo` = 1 everywhere, `f_s` 0, no agent proposals or labels: NaN)."""
    asked: np.ndarray | None = None
    """1 where the step's next take-over was the agent's ask (reil-ask); None reads as all 0."""

    def __post_init__(self):
        if self.asked is None:
            self.asked = np.zeros(len(self.r_task), np.int8)

    def __len__(self) -> int:
        return int(self.r_task.shape[0])


def _read_episodes(loc: DatasetLocation):
    import minari

    try:
        ds = minari.MinariDataset(loc.data_path)
        return ds, list(ds.iterate_episodes())
    except Exception as e:  # noqa: BLE001 - h5py/minari raise many types on a damaged file
        raise DatasetError(f"cannot read dataset {loc.dataset_id!r} ({loc.data_path}): {type(e).__name__}: {e}") from None


def load_transitions(spec, *, plain: bool = False) -> Transitions:
    """Read a dataset through Minari itself (so what trains is what Minari sees).

    A reil dataset (`reil record`, `reil teleop`, `reil robot`) gives its intervention infos.
    Any other Minari dataset is refused unless `plain`: then it must have `Box` observation and
    action spaces, and every step reads as a supervisor's (`Transitions.intervention` False), so
    that a learner trains on it as behaviour cloning on all steps; `meta["reil"]` then holds only
    the `env_id` of its `env_spec` (None without one)."""
    loc = locate(spec)
    meta = read_metadata(loc)
    r = meta.get("reil")
    if not (plain and not (isinstance(r, dict) and r.get("format") == FORMAT)):
        r = _check_reil(loc, meta)
        return _reil_transitions(loc, meta, r)
    return _plain_transitions(loc, meta)


def _plain_transitions(loc: DatasetLocation, meta: dict) -> Transitions:
    import gymnasium as gym

    ds, episodes = _read_episodes(loc)
    spaces = {"observation": ds.observation_space, "action": ds.action_space}
    wrong = [f"{k} space {type(v).__name__}" for k, v in spaces.items() if not isinstance(v, gym.spaces.Box)]
    if wrong:
        raise DatasetError(f"dataset {loc.dataset_id!r} has a {' and '.join(wrong)}; reil trains on Box "
                           f"observations and actions only")
    if not episodes:
        raise DatasetError(f"dataset {loc.dataset_id!r} has no episodes")
    cols: dict[str, list] = {k: [] for k in ("obs", "action", "r_task", "next_obs", "terminated", "truncated")}
    for ep in episodes:
        T = len(ep.rewards)
        o = np.asarray(ep.observations)
        if o.shape[0] != T + 1:
            raise DatasetError(f"dataset {loc.dataset_id!r} episode {ep.id} has inconsistent lengths")
        trunc = np.asarray(ep.truncations, bool).copy()
        term = np.asarray(ep.terminations, bool)
        if T and not (term[-1] or trunc[-1]):
            trunc[-1] = True  # an episode's end that is not the task's: cut, as reil stores one
        cols["obs"].append(o[:-1])
        cols["next_obs"].append(o[1:])
        cols["action"].append(np.asarray(ep.actions, np.float32).reshape(T, -1))
        cols["r_task"].append(np.asarray(ep.rewards, np.float32))
        cols["terminated"].append(term)
        cols["truncated"].append(trunc)
    out = {k: np.concatenate(v) for k, v in cols.items()}
    n, act_shape = len(out["r_task"]), out["action"].shape[1:]
    ones, zeros = np.ones(n, np.int8), np.zeros(n, np.int8)
    nan = np.full((n, *act_shape), np.nan, np.float32)
    spec = meta.get("env_spec")
    env_id = None
    if isinstance(spec, str):
        try:
            env_id = json.loads(spec).get("id")
        except (json.JSONDecodeError, AttributeError):
            env_id = None
    return Transitions(**out, f_demo=ones, f_demo_next=ones, f_s=zeros, agent_action=nan, label=nan.copy(),
                       episodes=len(episodes), meta={**meta, "reil": {"format": None, "task": None, "env_id": env_id}},
                       intervention=False)


def _reil_transitions(loc: DatasetLocation, meta: dict, r: dict) -> Transitions:
    _, episodes = _read_episodes(loc)
    if not episodes:
        raise DatasetError(f"dataset {loc.dataset_id!r} has no episodes")
    cols: dict[str, list] = {k: [] for k in ("obs", "action", "r_task", "next_obs", "terminated", "truncated",
                                              "f_demo", "f_demo_next", "f_s", "agent_action", "label", "asked")}
    for ep in episodes:
        infos = ep.infos or {}
        missing = [k for k in INFO_FIELDS if k not in infos]
        if missing:
            raise DatasetError(f"dataset {loc.dataset_id!r} episode {ep.id} lacks infos {', '.join(missing)}")
        T = len(ep.rewards)
        o = np.asarray(ep.observations)
        asked = np.asarray(infos["asked"], np.int8) if "asked" in infos else np.zeros(T + 1, np.int8)
        if o.shape[0] != T + 1 or asked.shape[0] != T + 1 or any(np.shape(infos[k])[0] != T + 1 for k in INFO_FIELDS):
            raise DatasetError(f"dataset {loc.dataset_id!r} episode {ep.id} has inconsistent lengths")
        f_demo = np.asarray(infos["f_demo"])
        cols["obs"].append(o[:-1])
        cols["next_obs"].append(o[1:])
        cols["action"].append(np.asarray(ep.actions, np.float32).reshape(T, -1))
        cols["r_task"].append(np.asarray(ep.rewards, np.float32))
        cols["terminated"].append(np.asarray(ep.terminations, bool))
        cols["truncated"].append(np.asarray(ep.truncations, bool))
        cols["f_demo"].append(f_demo[:-1])
        cols["f_demo_next"].append(f_demo[1:])
        cols["f_s"].append(np.asarray(infos["f_s"])[1:])
        cols["asked"].append(asked[1:])
        cols["agent_action"].append(np.asarray(infos["agent_action"], np.float32)[:-1].reshape(T, -1))
        cols["label"].append(np.asarray(infos["label"], np.float32)[:-1].reshape(T, -1))
    out = {k: np.concatenate(v) for k, v in cols.items()}
    return Transitions(**out, episodes=len(episodes), meta={**meta, "reil": r})
