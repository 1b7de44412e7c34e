"""The acting policy alone, out of reil: an ONNX file (onnxruntime, any language) or a
`jax.export` artefact, with no replay memory, critic or optimiser state (`reil export`,
`reil.load_policy`; docs/export.md).

A policy is exported as a `Program`: one pure JAX function of arrays, its named inputs and
outputs, and the metadata a robot needs (observation and action names, shapes, bounds, the
observation normalisation). Both formats are made from that one function, and `load_policy`
runs either through the same two wrappers as a run directory's JAX policy:

* `mlp` (CartPole, `reil.ReIL` runs): `action = f(obs)`, a batch of observations `(B, obs_dim)`.
* `sequence` (MimeticSNAIL, navigation): one control tick with its state as explicit inputs and
  outputs, `(action, p_tf, *state') = f(obs, f_demo_prev, prev_action, reset, *state)`. The state
  is the model's inference cache (conv ring buffers, attention K/V/t, position) plus the
  episode's time index. The run's demonstration is fed through the model at export time: the
  cache after it is a constant of the function, taken instead of the `state` inputs where
  `reset` is true, so a robot needs no demonstration, only `reset=True` on an episode's first
  tick (then `f_demo_prev` and `prev_action` are ignored, as `SequencePolicy.act` ignores them).

ONNX files are made with jax2onnx, which traces the JAX function itself (no TensorFlow or
PyTorch round trip, so what is exported is the code `reil` trains and acts with).
"""
from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Callable

import numpy as np

FORMATS = ("onnx", "jax")
JAX_EXPORT_MAGIC = "reil-jax-export"  # the `format` field of a `--format jax` file
META_KEY = "reil"  # the ONNX metadata_props key holding the JSON metadata (also flat keys, below)


@dataclasses.dataclass
class Program:
    """What an export writes: `fn(*inputs) -> tuple(outputs)` over arrays. `inputs`:
    `(name, shape, dtype)`, a shape's `"B"` a batch of any size; `init_state`: a sequence
    policy's state at an episode's start (the `state` inputs' values), None for an MLP."""

    family: str  # "mlp" or "sequence"
    fn: Callable
    inputs: list[tuple[str, tuple, str]]
    outputs: list[str]
    meta: dict
    init_state: list[np.ndarray] | None = None


# ---------------------------------------------------------------------- programs
def _bounds(x) -> list:
    """JSON-safe bounds: unbounded entries as null (JSON has no infinity; Gymnasium spaces also
    write "unbounded" as float32's largest number, CartPole's velocities do)."""
    big = float(np.finfo(np.float32).max)
    return [float(v) if np.isfinite(v) and abs(v) < big else None for v in np.ravel(np.asarray(x, np.float64))]


def space_meta(space, names=None, observation: bool = False) -> dict:
    """A Box space as metadata: shape, dtype, per-entry names (where the env declares them) and
    bounds (one number for an image). An observation's `normalisation` is null: reil's networks
    read raw observations (a uint8 image is scaled to [0, 1] inside the model, which is part of
    the exported function)."""
    n = int(np.prod(space.shape))
    small = n <= 64
    out = {"shape": [int(s) for s in space.shape], "dtype": str(np.dtype(space.dtype)),
           "names": list(names) if names is not None else None,
           "low": _bounds(space.low) if small else float(np.min(space.low)),
           "high": _bounds(space.high) if small else float(np.max(space.high))}
    return {**out, "normalisation": None} if observation else out


def mlp_program(actor, params, obs_dim: int, meta: dict) -> Program:
    """The MLP actor `(B, obs_dim) -> (B, act_dim)` (`reil.models.mlp.Actor`)."""
    import jax

    params = jax.tree.map(np.asarray, params)

    def fn(obs):
        return (actor.apply(params, obs),)

    return Program("mlp", fn, [("obs", ("B", int(obs_dim)), "float32")], ["action"],
                   {**meta, "family": "mlp", "interface": MLP_INTERFACE})


MLP_INTERFACE = ("inputs: obs float32 (B, obs_dim), raw observations; outputs: action float32 (B, act_dim), "
                 "within the action bounds")
SEQUENCE_INTERFACE = (
    "one control tick, batch 1. inputs: obs (1, *obs.shape) as the env gives it; f_demo_prev float32 (1,): 1 if "
    "the supervisor drove the previous tick, else 0; prev_action float32 (1, act_dim): the executed previous "
    "action; reset bool (1,): true on an episode's first tick (the other inputs but obs are then ignored); "
    "state_*: the next_state_* outputs of the previous tick (any values of those shapes when reset). outputs: "
    "action float32 (1, act_dim); p_tf float32 (1,): the model's probability that the task is done; next_state_*.")


def sequence_program(model, params, demo: dict | None, capacity: int, meta: dict) -> Program:
    """One tick of a MimeticSNAIL actor (`reil.models.snail`) conditioned on `demo` (see the
    module docstring), `capacity` frames of demonstration plus episode."""
    import jax
    import jax.numpy as jnp

    from reil.algorithms.sequence import EPISODE_START_F_DEMO_PREV, SequencePolicy
    from reil.models.snail import Inputs, MimeticSNAIL

    params = jax.tree.map(np.asarray, params)
    start = SequencePolicy(model, params, capacity)
    start.reset(demo)  # the demonstration through the model: the cache every episode starts from
    demo_len = int(start.n_frames)
    leaves0, treedef = jax.tree.flatten(start.cache)
    leaves0 = [np.asarray(x) for x in leaves0]
    state0 = [*leaves0, np.zeros((1,), np.float32)]  # + the episode's time index t of the last tick

    def fn(obs, f_demo_prev, prev_action, reset, *state):
        r = reset[0]
        cache = jax.tree.unflatten(treedef, [jnp.where(r, a0, a) for a0, a in zip(leaves0, state[:-1])])
        t = jnp.where(r, 1.0, state[-1] + 1.0)
        f_prev = jnp.where(r, EPISODE_START_F_DEMO_PREV, f_demo_prev)
        a_prev = jnp.where(r, 0.0, prev_action)
        inp = Inputs(obs=obs, f_demo_prev=f_prev, t=t, prev_action=a_prev if model.prev_action else None)
        (a, logit), new = model.apply(params, inp, cache, method=MimeticSNAIL.step)
        return (a, jax.nn.sigmoid(logit), *jax.tree.leaves(new), t)

    obs_meta = meta["observation"]
    names = [*(f"state_{p}" for p in _cache_names(start.cache)), "state_episode_t"]
    inputs = [("obs", (1, *obs_meta["shape"]), obs_meta["dtype"]), ("f_demo_prev", (1,), "float32"),
              ("prev_action", (1, int(model.act_dim)), "float32"), ("reset", (1,), "bool"),
              *((n, tuple(x.shape), str(x.dtype)) for n, x in zip(names, state0))]
    meta = {**meta, "family": "sequence", "interface": SEQUENCE_INTERFACE, "demo_len": demo_len,
            "capacity": int(capacity), "max_episode_steps": int(capacity) - demo_len}
    return Program("sequence", fn, inputs, ["action", "p_tf", *(f"next_{n}" for n in names)], meta, init_state=state0)


def _cache_names(cache) -> list[str]:
    out = []
    for field in cache._fields:
        v = getattr(cache, field)
        out += [f"{field}_{i}" for i in range(len(v))] if isinstance(v, tuple) else [field]
    return out


# ---------------------------------------------------------------------- writing
def export(program: Program, path: str | Path, fmt: str = "onnx") -> Path:
    """Write `program` to `path` as ONNX or as a `jax.export` artefact (atomically)."""
    from reil.data.atomic import atomic_write, make_dir

    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; choose from {', '.join(FORMATS)}")
    data = _onnx_bytes(program) if fmt == "onnx" else _jax_bytes(program)
    path = Path(path)
    make_dir(path.parent)
    atomic_write(path, data)
    return path


def _flat_meta(meta: dict) -> dict[str, str]:
    """metadata_props: the whole record as JSON under `reil`, and its top-level fields one a key
    (strings as they are, the rest JSON), for tools that list the properties."""
    out = {META_KEY: json.dumps(meta, sort_keys=True)}
    for k, v in meta.items():
        out[f"reil.{k}"] = v if isinstance(v, str) else json.dumps(v, sort_keys=True)
    return out


def _jax2onnx():
    """jax2onnx with its plugins for JAX and Flax loaded. Its first conversion otherwise
    imports every plugin, the Equinox ones and the examples too, which import Equinox and build
    and compile example models: about 10 CPU-seconds, against 2.5 for these (reil's networks
    are Flax linen modules). Through internals of jax2onnx 0.17 (`plugin_system`); where they
    are not there, the full import happens as usual."""
    import jax2onnx

    try:
        from jax2onnx.plugins import plugin_system as ps

        if not ps._already_imported_plugins:
            root = Path(ps.__file__).parent
            for tree in ("jax", "flax"):
                ps._import_tree(root / tree, f"jax2onnx.plugins.{tree}")
            ps._already_imported_plugins = True
    except (ImportError, AttributeError):
        pass
    return jax2onnx


def _onnx_bytes(program: Program) -> bytes:
    import jax

    jax2onnx = _jax2onnx()
    logging.getLogger("onnx_ir").setLevel(logging.ERROR)  # "value type for shape [] is not known": harmless
    specs = [tuple(s) if "B" in s else jax.ShapeDtypeStruct(s, np.dtype(d)) for _, s, d in program.inputs]
    model = jax2onnx.to_onnx(program.fn, specs, model_name=f"reil_{program.family}_policy",
                             input_names=[n for n, _, _ in program.inputs], output_names=program.outputs)
    for k, v in _flat_meta(program.meta).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    model.producer_name = "reil"
    return model.SerializeToString()


def _avals(program: Program):
    import jax
    from jax import export as jex

    out = []
    for _, shape, dtype in program.inputs:
        if "B" in shape:
            shape = (*jex.symbolic_shape("B"), *shape[1:])
        out.append(jax.ShapeDtypeStruct(shape, np.dtype(dtype)))
    return out


def _jax_bytes(program: Program) -> bytes:
    import jax
    import msgpack
    from jax import export as jex

    exported = jex.export(jax.jit(program.fn))(*_avals(program))
    record = {"format": JAX_EXPORT_MAGIC, "version": 1, "meta": json.dumps(program.meta, sort_keys=True),
              "inputs": [[n, list(s), d] for n, s, d in program.inputs], "outputs": program.outputs,
              "init_state": [[list(x.shape), str(x.dtype), x.tobytes()] for x in program.init_state or []],
              "exported": bytes(exported.serialize())}
    return msgpack.packb(record, use_bin_type=True)


# ---------------------------------------------------------------------- loading
def load_exported(path: str | Path):
    """The policy of an exported file: `.onnx` (onnxruntime) or `--format jax`."""
    path = Path(path)
    if path.suffix.lower() == ".onnx":
        return _load_onnx(path)
    rec = read_jax_record(path)
    if rec is None:
        raise ValueError(f"{path} is neither an ONNX file (.onnx) nor a reil `--format jax` export")
    return _load_jax(path, rec)


def read_jax_record(path: Path) -> dict | None:
    """The record of a `--format jax` file, or None when `path` is not one."""
    import msgpack

    try:
        rec = msgpack.unpackb(Path(path).read_bytes(), raw=False)
    except Exception:  # noqa: BLE001 - not msgpack at all: not ours
        return None
    return rec if isinstance(rec, dict) and rec.get("format") == JAX_EXPORT_MAGIC else None


def _load_onnx(path: Path):
    import onnx
    import onnxruntime as ort

    try:
        props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as e:  # noqa: BLE001 - a damaged or foreign file is one line
        raise ValueError(f"{path}: not a loadable ONNX file ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    if META_KEY not in props:
        raise ValueError(f"{path}: an ONNX file without reil's metadata (not made by `reil export`)")
    meta = json.loads(props[META_KEY])
    names = [i.name for i in sess.get_inputs()]
    outs = [o.name for o in sess.get_outputs()]

    def run(*args):
        return tuple(sess.run(outs, dict(zip(names, args))))

    state0 = [np.zeros(i.shape, _ORT_DTYPES[i.type]) for i in sess.get_inputs() if i.name.startswith("state_")]
    return wrap(meta, run, state0, source=str(path))


_ORT_DTYPES = {"tensor(float)": np.float32, "tensor(int32)": np.int32, "tensor(int64)": np.int64,
               "tensor(bool)": np.bool_, "tensor(uint8)": np.uint8}


def _load_jax(path: Path, rec: dict):
    from jax import export as jex

    try:
        exported = jex.deserialize(bytearray(rec["exported"]))
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"{path}: damaged `--format jax` export ({type(e).__name__}: {e})") from None
    meta = json.loads(rec["meta"])
    state0 = [np.frombuffer(b, np.dtype(d)).reshape(s).copy() for s, d, b in rec["init_state"]]

    def run(*args):
        return tuple(np.asarray(x) for x in exported.call(*args))

    return wrap(meta, run, state0, source=str(path))


def program_policy(program: Program, source: str | None = None):
    """A run directory's program as a policy (JAX, jitted), like a loaded export of it."""
    import jax

    jitted = jax.jit(program.fn)

    def run(*args):
        return tuple(np.asarray(x) for x in jitted(*args))

    return wrap(program.meta, run, program.init_state or [], source=source)


def wrap(meta: dict, run: Callable, state0: list, source: str | None = None):
    if meta.get("family") == "sequence":
        return SequenceStepPolicy(run, meta, state0, source)
    if meta.get("family") == "mlp":
        return ArrayPolicy(run, meta, source)
    raise ValueError(f"{source}: unknown policy family {meta.get('family')!r} in its metadata")


class ArrayPolicy:
    """An exported MLP policy: `policy(obs) -> action`, NumPy in and out, one observation
    `(obs_dim,)` or a batch `(N, obs_dim)`; `reset`/`act` as `reil.models.policy.Policy`."""

    def __init__(self, run: Callable, meta: dict, source: str | None = None):
        self._run, self.meta, self.source = run, meta, source
        self.obs_dim = int(np.prod(meta["observation"]["shape"]))
        self.action_shape = tuple(meta["action"]["shape"])

    @property
    def low(self) -> np.ndarray:
        return np.asarray(self.meta["action"]["low"], np.float32).reshape(self.action_shape)

    @property
    def high(self) -> np.ndarray:
        return np.asarray(self.meta["action"]["high"], np.float32).reshape(self.action_shape)

    def __call__(self, obs) -> np.ndarray:
        from reil.models.policy import call_batched

        return call_batched(obs, self.obs_dim, self.action_shape, lambda x: self._run(x)[0])

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        return self(obs)


class SequenceStepPolicy:
    """A sequence policy (navigation), one episode at a time: `reset()` at an episode's start,
    then `policy(obs, f_demo_prev=0.0, prev_action=None) -> action` once per control tick (one
    observation, unbatched: the cache is one robot's). `f_demo_prev`: 1.0 if the supervisor drove
    the previous tick; `prev_action`: the executed previous action (default: this policy's last
    output). `p_tf` holds the last tick's probability that the task is done. The same numbers as
    `reil.algorithms.sequence.SequencePolicy` conditioned on the run's demonstration."""

    def __init__(self, run: Callable, meta: dict, state0: list, source: str | None = None):
        self._run, self.meta, self.source = run, meta, source
        self._state0 = [np.asarray(s) for s in state0]
        self.obs_shape = tuple(meta["observation"]["shape"])
        self.obs_dtype = np.dtype(meta["observation"]["dtype"])
        self.action_shape = tuple(meta["action"]["shape"])
        self.max_episode_steps = int(meta["max_episode_steps"])
        self.reset()

    def reset(self) -> None:
        self._state, self._fresh, self.t, self.p_tf = self._state0, True, 0, float("nan")
        self._last = np.zeros(self.action_shape, np.float32)

    def __call__(self, obs, f_demo_prev: float = 0.0, prev_action=None) -> np.ndarray:
        x = np.asarray(obs)
        if x.shape != self.obs_shape:
            raise ValueError(f"policy expects one observation of shape {self.obs_shape}, got {x.shape} "
                             "(a sequence policy runs one episode at a time: no batch)")
        if self.t >= self.max_episode_steps:
            raise RuntimeError(f"context capacity exceeded: this policy acts for at most {self.max_episode_steps} "
                               "ticks per episode (call reset() between episodes)")
        a_prev = self._last if prev_action is None else np.asarray(prev_action, np.float32).reshape(self.action_shape)
        out = self._run(x.astype(self.obs_dtype)[None], np.asarray([f_demo_prev], np.float32), a_prev[None],
                        np.asarray([self._fresh]), *self._state)
        a, p_tf, self._state = np.asarray(out[0])[0], float(np.asarray(out[1])[0]), list(out[2:])
        self._fresh, self.t, self.p_tf, self._last = False, self.t + 1, p_tf, a.astype(np.float32)
        return a

    def act(self, obs, f_demo_prev: float = 0.0, prev_action=None):
        """`(action, p_tf)`, as `SequencePolicy.act`."""
        a = self(obs, f_demo_prev, prev_action)
        return a, self.p_tf


__all__ = ["FORMATS", "Program", "space_meta", "mlp_program", "sequence_program", "export", "load_exported",
           "read_jax_record", "program_policy", "ArrayPolicy", "SequenceStepPolicy"]
