"""Reading a PyTorch state dict (`torch.save(model.state_dict(), PATH)`) with the standard library
and NumPy, without torch, and turning an MLP actor's state dict into our `Actor`'s parameters
(`reil expert import`: the authors' CartPole expert is such a file).

The file (torch's format since 1.6) is a zip archive of one folder `NAME/` holding `data.pkl`, a
pickle of the state dict whose tensors are `torch._utils._rebuild_tensor_v2(storage, offset, size,
stride, requires_grad, hooks)` calls over persistent ids `('storage', torch.FloatStorage, KEY,
LOCATION, NUMEL)`, and each storage's raw bytes as `NAME/data/KEY`, plus `NAME/byteorder`
("little" or "big"; absent in files from before torch 1.10, which are little-endian).

Unpickling runs only the names a state dict of tensors needs (`ALLOWED`), the idea of torch's own
`weights_only` loader: a pickle is a program, and a downloaded `.pth` naming anything else (e.g.
`os.system`) is refused, never run. Storages of every dtype with a torch storage class are read
(`STORAGES`; bfloat16 as float32), either byte order; `linear_chain` then accepts the floating
ones (float32, float64, float16, bfloat16) as an actor's weights. Only the state dict's tensors
are kept: `_metadata` (module versions) is dropped.

Errors are `ValueError` / `FileNotFoundError` lines naming the file; the CLI prints them as one line.
"""
from __future__ import annotations

import io
import pickle
import re
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import NamedTuple

import numpy as np

# the pickled magic number that starts torch's legacy (pre-1.6, non-zip) format
LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
LEGACY_HINT = "legacy format: re-save it with torch.save(..., _use_new_zipfile_serialization=True)"

# storage class -> NumPy dtype ("bf16": read as float32, which NumPy lacks bfloat16 for)
STORAGES = {"FloatStorage": "f4", "DoubleStorage": "f8", "HalfStorage": "f2", "BFloat16Storage": "bf16",
            "LongStorage": "i8", "IntStorage": "i4", "ShortStorage": "i2", "CharStorage": "i1", "ByteStorage": "u1",
            "BoolStorage": "b1", "ComplexFloatStorage": "c8", "ComplexDoubleStorage": "c16"}


class StorageType(NamedTuple):
    """What a pickled `torch.FloatStorage` (etc.) becomes: only its name is used."""

    name: str


class Tensor(NamedTuple):
    """A tensor as the pickle describes it; made an array once the storages are at hand."""

    storage: "Storage"
    offset: int
    size: tuple
    stride: tuple


class Storage(NamedTuple):
    key: str
    type: StorageType
    numel: int


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False, backward_hooks=None,
                       metadata=None):
    if not isinstance(storage, Storage):
        raise _Refused("a tensor not built on a storage of the archive")
    return Tensor(storage, int(storage_offset), tuple(int(s) for s in size), tuple(int(s) for s in stride))


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None):
    # `state_dict(keep_vars=True)` or a dict of `nn.Parameter`s: the parameter is its tensor
    return data


ALLOWED = {("collections", "OrderedDict"): OrderedDict,
           ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
           ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
           **{("torch", name): StorageType(name) for name in STORAGES}}


class _Refused(Exception):
    pass


class _Unpickler(pickle.Unpickler):
    def __init__(self, data: bytes):
        super().__init__(io.BytesIO(data))

    def find_class(self, module, name):
        try:
            return ALLOWED[(module, name)]
        except KeyError:
            raise _Refused(f"the pickle names {module}.{name}, which a state dict of tensors does not hold "
                           f"(allowed: {', '.join(f'{m}.{n}' for m, n in ALLOWED if not n.endswith('Storage'))} "
                           "and torch's storage types); refused, nothing of it was run") from None

    def persistent_load(self, pid):
        if (not isinstance(pid, tuple) or len(pid) != 5 or pid[0] != "storage"
                or not isinstance(pid[1], StorageType)):
            raise _Refused(f"a persistent id {str(pid)[:80]} that is no tensor storage")
        return Storage(str(pid[2]), pid[1], int(pid[4]))


def read_state_dict(path: str | Path) -> "OrderedDict[str, np.ndarray]":
    """The tensors of the state dict saved at `path`, in the file's order, as NumPy arrays of their
    dtype (bfloat16 as float32)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such file: {path}")
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory, not a .pth file")
    with open(path, "rb") as f:
        head = f.read(512)
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path}: {_not_zip(head)}")
    try:
        with zipfile.ZipFile(path) as z:
            return _read_archive(path, z)
    except (zipfile.BadZipFile, EOFError, OSError) as e:  # a bad CRC or a cut local entry
        raise ValueError(f"{path}: corrupt or truncated zip archive ({e})") from None


def _not_zip(head: bytes) -> str:
    if head[:4] == b"PK\x03\x04":  # a zip's first entry without its closing directory: cut short
        return "truncated: a zip archive without its end (the download or copy stopped early?)"
    # the legacy format is a pickle (protocol 2) of the magic number as an 80-bit long, then more pickles
    if head[:1] == b"\x80" and head[2:4] == b"\x8a\x0a" and int.from_bytes(head[4:14], "little") == LEGACY_MAGIC:
        return LEGACY_HINT
    if head[257:262] == b"ustar":  # torch's tar format, older still
        return LEGACY_HINT
    if not head:
        return "empty file, not a PyTorch .pth"
    return "not a PyTorch .pth file (expected a zip archive as torch.save writes since torch 1.6)"


def _read_archive(path: Path, z: zipfile.ZipFile) -> "OrderedDict[str, np.ndarray]":
    names = z.namelist()
    pkls = [n for n in names if re.fullmatch(r"[^/]+/data\.pkl", n)]
    if any(re.fullmatch(r"[^/]+/(constants\.pkl|code/.*)", n) for n in names):
        raise ValueError(f"{path}: a TorchScript archive (torch.jit.save), not a state dict: save the model's "
                         "state_dict() with torch.save and import that")
    if len(pkls) != 1:
        raise ValueError(f"{path}: a zip archive but not torch.save's (no NAME/data.pkl)")
    root = pkls[0].split("/")[0]
    order = z.read(f"{root}/byteorder").decode(errors="replace").strip() if f"{root}/byteorder" in names else "little"
    if order not in ("little", "big"):
        raise ValueError(f"{path}: unknown byte order {order!r} (expected little or big)")
    try:
        obj = _Unpickler(z.read(pkls[0])).load()
    except _Refused as e:
        raise ValueError(f"{path}: {e}") from None
    except Exception as e:  # noqa: BLE001 - any other unpickling failure: a damaged pickle
        raise ValueError(f"{path}: unreadable data.pkl ({type(e).__name__}: {e})") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: holds a {type(obj).__name__}, not a state dict "
                         "(torch.save(model.state_dict(), PATH))")
    out: OrderedDict[str, np.ndarray] = OrderedDict()
    for key, t in obj.items():
        if not isinstance(t, Tensor):
            raise ValueError(f"{path}: entry {key!r} holds {type(t).__name__}, not a tensor: not a plain state dict")
        out[str(key)] = _tensor(path, z, root, order, str(key), t)
    return out


def _tensor(path: Path, z: zipfile.ZipFile, root: str, order: str, key: str, t: Tensor) -> np.ndarray:
    code = STORAGES[t.storage.type.name]
    end = ">" if order == "big" else "<"
    itemsize = 2 if code == "bf16" else int(code[1:])
    try:
        raw = z.read(f"{root}/data/{t.storage.key}")
    except KeyError:
        raise ValueError(f"{path}: tensor {key!r} names storage {t.storage.key!r}, which the archive lacks") from None
    if len(raw) < t.storage.numel * itemsize:
        raise ValueError(f"{path}: storage {t.storage.key!r} of tensor {key!r} has {len(raw)} bytes, "
                         f"{t.storage.numel * itemsize} expected (truncated?)")
    if code == "bf16":  # bfloat16 is float32's top half
        flat = (np.frombuffer(raw, f"{end}u2", t.storage.numel).astype(np.uint32) << 16).view(np.float32)
    else:
        flat = np.frombuffer(raw, code if code in ("b1", "i1", "u1") else f"{end}{code}", t.storage.numel)
    if any(s < 0 for s in t.size) or any(s < 0 for s in t.stride) or len(t.size) != len(t.stride) or t.offset < 0:
        raise ValueError(f"{path}: tensor {key!r} has size {t.size}, stride {t.stride}, offset {t.offset}")
    if not all(t.size):
        return np.zeros(t.size, flat.dtype.newbyteorder("="))
    last = t.offset + sum((n - 1) * s for n, s in zip(t.size, t.stride))  # the last element the view reads
    if last >= t.storage.numel:
        raise ValueError(f"{path}: tensor {key!r} (size {t.size}, stride {t.stride}, offset {t.offset}) reaches "
                         f"past its storage of {t.storage.numel} elements")
    view = np.lib.stride_tricks.as_strided(flat[t.offset:], shape=t.size,
                                           strides=tuple(s * flat.itemsize for s in t.stride), writeable=False)
    return np.array(view, dtype=flat.dtype.newbyteorder("="))  # a copy, in this machine's byte order


class Linear(NamedTuple):
    """One `nn.Linear` of the state dict: torch's weight is (out, in), `y = x W^T + b`."""

    name: str
    weight: np.ndarray
    bias: np.ndarray


def linear_chain(state: "OrderedDict[str, np.ndarray]", source: str = "the state dict") -> list[Linear]:
    """The state dict as `nn.Linear` layers applied in its order (torch lists a module's layers
    in the order `__init__` assigns them, the order the authors' `NNActor.forward` applies them:
    `linear`, `hidden`, `output`); each layer must take as many inputs as the one before gives.
    Anything else (other keys, a missing bias, shapes that do not chain) is a ValueError saying
    what was expected and what was found."""
    form = "NAME.weight (out, in) then NAME.bias (out,) for each nn.Linear, in order"
    items = list(state.items())
    if not items:
        raise ValueError(f"{source} is empty; expected an MLP actor's state dict: {form}")
    other = [k for k in state if not (k.endswith(".weight") or k.endswith(".bias"))]
    if other:
        raise ValueError(f"{source}: expected only nn.Linear layers ({form}); found "
                         f"{', '.join(map(repr, other[:3]))}{' ...' if len(other) > 3 else ''}")
    layers: list[Linear] = []
    for i in range(0, len(items), 2):
        wk, w = items[i]
        bk, b = items[i + 1] if i + 1 < len(items) else ("nothing", None)
        name = wk[: -len(".weight")] if wk.endswith(".weight") else None
        if name is None or bk != f"{name}.bias":
            raise ValueError(f"{source}: expected {form}; found {wk!r} then {bk!r}")
        if w.ndim != 2 or b.shape != (w.shape[0],):
            raise ValueError(f"{source}: layer {name!r} expected weight (out, in) and bias (out,), found "
                             f"{wk} {tuple(w.shape)} and {bk} {tuple(b.shape)}")
        if layers and w.shape[1] != layers[-1].weight.shape[0]:
            prev = layers[-1]
            raise ValueError(f"{source}: layer {name!r} takes {w.shape[1]} inputs but {prev.name!r} before it gives "
                             f"{prev.weight.shape[0]} (expected {name}.weight of shape ({w.shape[0]}, "
                             f"{prev.weight.shape[0]}), found {tuple(w.shape)})")
        for k, v in ((wk, w), (bk, b)):
            if v.dtype.kind != "f":
                raise ValueError(f"{source}: tensor {k!r} is {v.dtype.name}; an actor's weights are floating point "
                                 "(float32, float64, float16 or bfloat16)")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ValueError(f"{source}: layer {name!r} has non-finite weights (NaN or inf)")
        layers.append(Linear(name, w, b))
    return layers


def actor_params(layers: list[Linear]) -> dict:
    """`reil.models.mlp.Actor`'s parameters for `layers` (hidden widths `out` of all but the last):
    Flax's `TorchDense` computes `x @ kernel + bias`, so its kernel is torch's weight transposed."""
    return {"params": {"MLP_0": {f"TorchDense_{i}": {"kernel": np.ascontiguousarray(l.weight.T, np.float32),
                                                     "bias": np.asarray(l.bias, np.float32)}
                                 for i, l in enumerate(layers)}}}
