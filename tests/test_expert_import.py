"""`reil expert import PATH.pth`: a PyTorch actor's state dict read without torch becomes an
expert checkpoint that acts as torch did; anything else is one line on stderr, nothing written.

The fixtures are made with torch by tests/fixtures/make_torch_actor.py (torch is not needed here).
"""
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from reil.cli.main import main
from reil.models.policy import load_policy
from reil.models.torch_state import linear_chain, read_state_dict

FIX = Path(__file__).resolve().parent / "fixtures"
EXPECTED = json.loads((FIX / "torch_actor_actions.json").read_text())
OBS = np.asarray(EXPECTED["observations"], np.float32)


def _import(tmp_path, src, *extra):
    out = tmp_path / "expert.msgpack"
    return main(["expert", "import", str(src), "--out", str(out), *extra]), out


def _rewrite(src: Path, dst: Path, change) -> Path:
    """A copy of the zip `src` at `dst` with `change(name, data)` as each entry's data (None: dropped)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_STORED) as zout:
        for name in zin.namelist():
            data = change(name, zin.read(name))
            if data is not None:
                zout.writestr(name, data)
    return dst


@pytest.mark.parametrize("name", ["torch_actor.pth", "torch_actor_deep.pth"])
def test_imported_actor_acts_as_torch_did(tmp_path, capsys, name):
    # torch_actor: the authors' NNActor form (linear, hidden, output; SiLU; tanh), float32;
    # torch_actor_deep: three hidden layers of other widths, ReLU, float64, one weight a strided
    # view at an offset into a storage its bias shares
    spec = EXPECTED["actors"][name]
    rc, out = _import(tmp_path, FIX / name, "--activation", spec["activation"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["hidden"] == spec["hidden"] and printed["obs_dim"] == 4 and printed["act_dim"] == 1
    if name == "torch_actor.pth":
        assert [(l["name"], l["weight"], l["bias"]) for l in printed["layers"]] == [
            ("linear", [16, 4], [16]), ("hidden", [16, 16], [16]), ("output", [1, 16], [1])]
    params, meta, act = load_policy(out)
    assert meta["squash"] == "tanh" and meta["low"] == [-1.0] and meta["high"] == [1.0]
    assert meta["activation"] == spec["activation"] and meta["trained_with"]["command"] == "reil expert import"
    want = np.asarray(spec["actions"])
    assert (np.abs(want) < 0.9).all()  # away from saturation, where tanh would hide a wrong weight
    # float32 here against torch's float32 (float64 for the deep one) in another summation order:
    # a few float32 steps, about 1e-7 relative
    np.testing.assert_allclose(np.asarray(act(params, OBS)), want, rtol=1e-5)


def test_imported_expert_is_a_cartpole_supervisor(tmp_path, capsys):
    # what `--expert CHECKPOINT` (reil train / bench cartpole) and `reil expert check --path` check and load
    from reil.supervisors.cartpole import DGoodSupervisor, ExpertPolicy, supervisor_record

    rc, out = _import(tmp_path, FIX / "torch_actor.pth")
    assert rc == 0
    record = supervisor_record(expert=out)
    assert record["expert"]["path"] == str(out.resolve())
    sup = DGoodSupervisor(ExpertPolicy(out))
    far = OBS[0] + np.array([0.0, 0.0, 0.3, 0.0], np.float32)  # the pole 17 degrees over: outside D_good
    assert sup.wants_control(far)
    np.testing.assert_allclose(sup.act(OBS[:1])[0], EXPECTED["actors"]["torch_actor.pth"]["actions"][0], rtol=1e-5)


@pytest.mark.parametrize("order", ["big", None])
def test_byte_order_record_is_obeyed(tmp_path, order):
    # torch writes `byteorder` since 1.10; without it (the authors' file) the storages are little-endian
    src = FIX / "torch_actor.pth"

    def change(name, data):
        if name.endswith("/byteorder"):
            return order
        if "/data/" in name and order == "big":
            return np.frombuffer(data, "<f4").astype(">f4").tobytes()
        return data

    swapped = read_state_dict(_rewrite(src, tmp_path / "swapped.pth", change))
    plain = read_state_dict(src)
    assert list(swapped) == list(plain)
    for k in plain:
        np.testing.assert_array_equal(swapped[k], plain[k])


def test_half_and_bfloat16_storages_read_as_their_values():
    f32 = read_state_dict(FIX / "torch_actor.pth")
    half, bf16 = read_state_dict(FIX / "torch_actor_half.pth"), read_state_dict(FIX / "torch_actor_bf16.pth")
    for k, v in f32.items():
        np.testing.assert_array_equal(half[k], v.astype(np.float16))  # both round to nearest even
        u = v.view(np.uint32).astype(np.uint64)
        nearest_even = (((u + 0x7FFF + ((u >> 16) & 1)) >> 16) << 16).astype(np.uint32).view(np.float32)
        assert bf16[k].dtype == np.float32
        np.testing.assert_array_equal(bf16[k], nearest_even)


def _refused_pickle(marker: Path) -> bytes:
    # a pickle that would run `os.system("touch MARKER")`: the reader must refuse it unrun
    return b"cos\nsystem\n(S'touch " + str(marker).encode() + b"'\ntR."


def _truncated(tmp_path):
    data = (FIX / "torch_actor.pth").read_bytes()
    (tmp_path / "cut.pth").write_bytes(data[: len(data) // 2])
    return tmp_path / "cut.pth"


def _bad_crc(tmp_path):
    src = FIX / "torch_actor.pth"
    data = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as z:
        info = z.getinfo("torch_actor/data/2")  # hidden.weight's storage
    name_len, extra_len = int.from_bytes(data[info.header_offset + 26: info.header_offset + 28], "little"), \
        int.from_bytes(data[info.header_offset + 28: info.header_offset + 30], "little")
    data[info.header_offset + 30 + name_len + extra_len + 100] ^= 0xFF
    (tmp_path / "flipped.pth").write_bytes(bytes(data))
    return tmp_path / "flipped.pth"


def _not_zip(tmp_path):
    (tmp_path / "notes.pth").write_text("linear.weight 0.1 0.2\n")
    return tmp_path / "notes.pth"


def _evil(tmp_path):
    return _rewrite(FIX / "torch_actor.pth", tmp_path / "evil.pth",
                    lambda n, d: _refused_pickle(tmp_path / "ran") if n.endswith("data.pkl") else d)


def _not_a_state_dict(tmp_path):
    # {"epoch": 3}, as a training checkpoint holds beside its state dicts
    return _rewrite(FIX / "torch_actor.pth", tmp_path / "ckpt.pth",
                    lambda n, d: b"\x80\x02}q\x00(X\x05\x00\x00\x00epochq\x01K\x03u." if n.endswith("data.pkl") else d)


@pytest.mark.parametrize("make,needle", [
    (lambda t: t / "missing.pth", "no such file"),
    (_not_zip, "not a PyTorch .pth file"),
    (lambda t: FIX / "torch_actor_legacy.pth",
     "legacy format: re-save it with torch.save(..., _use_new_zipfile_serialization=True)"),
    (lambda t: FIX / "torch_actor_script.pt", "a TorchScript archive"),
    (_truncated, "truncated"),
    (_bad_crc, "corrupt or truncated zip archive (Bad CRC-32"),
    (_evil, "the pickle names os.system"),
    (_not_a_state_dict, "entry 'epoch' holds int, not a tensor"),
    (lambda t: FIX / "torch_batchnorm.pth", "expected only nn.Linear layers"),
    (lambda t: FIX / "torch_bad_chain.pth", "layer 'hidden' takes 8 inputs but 'linear' before it gives 16"),
    (lambda t: FIX / "torch_actor_int.pth", "tensor 'linear.weight' is int64"),
])
def test_bad_pth_is_one_line_error_and_nothing_written(tmp_path, capsys, make, needle):
    rc, out = _import(tmp_path, make(tmp_path))
    err = capsys.readouterr().err
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], err
    assert not out.exists() and not out.with_suffix(".json").exists() and not (tmp_path / "ran").exists()


def test_out_named_like_its_own_sidecar_is_refused(tmp_path, capsys):
    out = tmp_path / "expert.json"
    assert main(["expert", "import", str(FIX / "torch_actor.pth"), "--out", str(out)]) == 2
    assert "sidecar" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("state,needle", [
    ({"a.weight": np.zeros((3, 4)), "b.bias": np.zeros(3)}, "found 'a.weight' then 'b.bias'"),
    ({"a.weight": np.zeros((3, 4))}, "found 'a.weight' then 'nothing'"),
    ({"a.weight": np.zeros((3, 4, 1)), "a.bias": np.zeros(3)}, "found a.weight (3, 4, 1) and a.bias (3,)"),
    ({"a.weight": np.zeros((3, 4)), "a.bias": np.zeros(2)}, "found a.weight (3, 4) and a.bias (2,)"),
    ({"a.weight": np.full((3, 4), np.nan), "a.bias": np.zeros(3)}, "non-finite"),
    ({}, "is empty"),
])
def test_state_dicts_not_a_linear_chain_say_what_was_expected(state, needle):
    with pytest.raises(ValueError) as e:
        linear_chain(state, "s.pth")
    assert needle in str(e.value) and "\n" not in str(e.value)
