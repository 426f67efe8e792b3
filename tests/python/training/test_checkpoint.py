"""Checkpoint files (mate.training.checkpoint): bit-exact round trips, integrity, no code execution, fuzzing."""

from __future__ import annotations

import hashlib
import io
import math
import os
import pickle
import random
import struct
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")

from mate.config.train import TrainConfig  # noqa: E402
from mate.errors import (  # noqa: E402
    CheckpointEncodeError,
    MateIOError,  # noqa: E402
    TrainingError,  # noqa: E402
)
from mate.training import checkpoint as ck  # noqa: E402
from mate.training.checkpoint import (  # noqa: E402
    CHECKPOINT_NAME,
    FORMAT_VERSION,
    decode_checkpoint,
    encode_checkpoint,
    load_checkpoint,
    read_checkpoint,
    resolve_checkpoint,
    save_checkpoint,
)


def _raw(t: Any) -> bytes:
    t = t.detach().contiguous()
    if t.dtype == torch.bfloat16:  # numpy has no bfloat16: compare its bits
        t = t.view(torch.int16)
    return t.numpy().tobytes()


def _same(a: Any, b: Any, where: str = "") -> None:
    """Deep equality that is bitwise for tensors and arrays and strict about types."""
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and a.requires_grad == b.requires_grad, where
        assert a.device == b.device, where
        assert _raw(a) == _raw(b), where
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), where
    elif isinstance(a, np.generic):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), where
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
        assert getattr(a, "_metadata", None) == getattr(b, "_metadata", None), where
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and math.isnan(a):
        assert math.isnan(b), where
    else:
        assert a == b, where


def _net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.GRUCell(7, 3), torch.nn.LayerNorm(3))


def _payload() -> dict[str, Any]:
    """A payload shaped like a training checkpoint (see the module docstring of mate.training.checkpoint)."""
    net = _net()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net[0](torch.randn(4, 5)).sum().backward()
    opt.step()
    np_rng = np.random.default_rng(3)
    base = torch.arange(24, dtype=torch.float32).reshape(4, 6)
    return {
        "format": 1,
        "config": TrainConfig().to_dict(),
        "env_spec": {"task": "lbf-8x8-2p-2f", "n_agents": 2, "obs_dim": 75, "n_actions": 6},
        "agent": net.state_dict(),
        "optimiser": opt.state_dict(),
        "counters": {"global_step": 2**62 + 1, "recent": [0.5, -1.25, float("nan"), float("inf"), -float("inf"), -0.0]},
        "rng": {
            "torch": torch.get_rng_state(),
            "numpy_legacy": np.random.RandomState(7).get_state(),
            "numpy": np_rng.bit_generator.state,
            "python": random.Random(11).getstate(),
        },
        "tensors": {
            "bf16": torch.randn(3, 2).to(torch.bfloat16),
            "f16": torch.tensor([65504.0, -0.0, 1e-7], dtype=torch.float16),
            "f64": torch.tensor([math.pi, float("nan"), -float("inf")], dtype=torch.float64),
            "i64": torch.tensor([-(2**63), 2**63 - 1]),
            "i32": torch.tensor([1, -2], dtype=torch.int32),
            "u8": torch.tensor([0, 255], dtype=torch.uint8),
            "bool": torch.tensor([[True, False]]),
            "scalar": torch.tensor(2.5),
            "empty": torch.zeros(0, 3),
            "transposed": base.t(),  # non-contiguous
            "view": base[1:3, ::2],
            "neg_nan": torch.tensor([struct.unpack("<f", b"\x01\x00\xc0\xff")[0]], dtype=torch.float32),
            "param": torch.nn.Parameter(torch.ones(2)),
            "grad": torch.ones(2, requires_grad=True),
        },
        "numpy": {
            "obs": np_rng.standard_normal((2, 3)).astype(np.float32),
            "done": np.array([True, False]),
            "u64": np.array([2**64 - 1], dtype=np.uint64),
            "fortran": np.asfortranarray(np.arange(6, dtype=np.int16).reshape(2, 3)),
            "zero_d": np.array(3.0),
            "scalar_f32": np.float32(1.5),
            "scalar_i64": np.int64(-3),
        },
        "plain": {
            "bytes": b"\x00\xffstate",
            "bytearray": bytearray(b"ab"),
            "tuple": (1, (2, "x"), None),
            "int_keys": {0: "a", 7: (1,), (1, 2): "tuple key"},
            "tag_key": {"__t__": "not a tag"},
            "big": 10**40,
            "text": "ünïcode ✓",
            "empty_list": [],
            "empty_dict": {},
            "size": torch.Size([2, 3]),
        },
        "mate": None,
        "logs": {"sizes": {"episodes.csv": 12}, "sha256": {"episodes.csv": "0" * 64}},
    }


# ---------------------------------------------------------------------------------------------
# round trips


def test_round_trip_is_bit_exact_with_types_and_dtypes(tmp_path: Path) -> None:
    payload = _payload()
    path = tmp_path / CHECKPOINT_NAME
    save_checkpoint(path, payload)
    back = read_checkpoint(path)
    expected = dict(payload)
    t = dict(payload["tensors"])
    t["transposed"] = t["transposed"].contiguous()  # stored with its own contiguous storage
    t["view"] = t["view"].contiguous()
    expected["tensors"] = t
    _same(expected, back)
    assert back["plain"]["int_keys"][(1, 2)] == "tuple key"
    assert math.copysign(1.0, back["counters"]["recent"][5]) == -1.0
    assert back["tensors"]["neg_nan"].view(torch.int32).item() == payload["tensors"]["neg_nan"].view(torch.int32).item()
    assert isinstance(back["tensors"]["param"], torch.nn.Parameter)
    assert back["agent"]._metadata == payload["agent"]._metadata
    # the same bytes every time: a checkpoint is a deterministic function of its payload
    assert encode_checkpoint(payload) == encode_checkpoint(payload) == path.read_bytes()


def test_restored_rng_and_optimiser_continue_identically(tmp_path: Path) -> None:
    torch.manual_seed(5)
    np.random.seed(5)
    net = _net()
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)

    def step(model: torch.nn.Module, optim: torch.optim.Optimizer) -> None:
        x = torch.randn(8, 5)
        h = model[0](x)
        loss = model[2](model[1](h)).pow(2).mean() + float(np.random.standard_normal())
        optim.zero_grad()
        loss.backward()
        optim.step()

    step(net, opt)
    save_checkpoint(
        tmp_path / CHECKPOINT_NAME,
        {
            "config": TrainConfig().to_dict(),
            "env_spec": {},
            "agent": net.state_dict(),
            "optimiser": opt.state_dict(),
            "counters": {},
            "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state()},
        },
    )
    for _ in range(3):
        step(net, opt)
    want = [p.detach().clone() for p in net.parameters()]

    ckpt = read_checkpoint(tmp_path)
    net2 = _net()
    net2.load_state_dict(ckpt["agent"])
    opt2 = torch.optim.Adam(net2.parameters(), lr=1e-2)
    opt2.load_state_dict(ckpt["optimiser"])
    torch.set_rng_state(ckpt["rng"]["torch"])
    np.random.set_state(ckpt["rng"]["numpy"])
    for _ in range(3):
        step(net2, opt2)
    for a, b in zip(want, net2.parameters(), strict=True):
        assert torch.equal(a.view(torch.int32), b.detach().view(torch.int32))


def test_one_tensor_twice_is_one_tensor_again() -> None:
    t = torch.randn(3)
    back = decode_checkpoint(encode_checkpoint({"a": t, "b": [t]}))
    assert back["a"] is back["b"][0]


@pytest.mark.parametrize(
    "value",
    [
        object(),
        {1, 2},
        np.array([object()], dtype=object),
        lambda: 0,
        Path("x"),
        OrderedDict,
        torch.zeros(2).to_sparse(),
        np.zeros(2, dtype=[("a", "i4")]),
    ],
)
def test_values_a_checkpoint_cannot_hold_are_refused_naming_where(tmp_path: Path, value: Any) -> None:
    with pytest.raises(CheckpointEncodeError, match=r"payload\['outer'\]\[1\]") as info:
        save_checkpoint(tmp_path / CHECKPOINT_NAME, {"outer": [0, value]})
    assert isinstance(info.value, TrainingError)
    assert not (tmp_path / CHECKPOINT_NAME).exists()


def test_subclasses_of_plain_types_are_refused() -> None:
    from collections import defaultdict, namedtuple

    class MyInt(int):
        pass

    pair = namedtuple("pair", "a b")
    for value in (pair(1, 2), defaultdict(int), MyInt(3)):
        with pytest.raises(CheckpointEncodeError):
            encode_checkpoint({"x": value})
    with pytest.raises(CheckpointEncodeError, match="must be a dict"):
        encode_checkpoint([1])  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# integrity and safety


def test_every_single_bit_flip_is_a_clear_error_naming_the_file(tmp_path: Path) -> None:
    data = encode_checkpoint({"config": TrainConfig().to_dict(), "w": torch.arange(4.0), "counters": {"step": 5}})
    path = tmp_path / CHECKPOINT_NAME
    decode_checkpoint(data, path)  # intact: fine
    for bit in range(len(data) * 8):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(TrainingError, match=str(path)):
            decode_checkpoint(bytes(flipped), path)
    # and through the file, for a few positions
    for pos in (0, 20, len(data) // 2, len(data) - 1):
        flipped = bytearray(data)
        flipped[pos] ^= 0x10
        path.write_bytes(bytes(flipped))
        with pytest.raises(TrainingError, match=str(path)):
            read_checkpoint(path)


def test_truncations_and_empty_files_are_errors(tmp_path: Path) -> None:
    data = encode_checkpoint(_payload())
    path = tmp_path / CHECKPOINT_NAME
    for cut in (0, 1, 16, 17, 30, 90, 100, len(data) // 2, len(data) - 1):
        path.write_bytes(data[:cut])
        with pytest.raises(TrainingError, match=str(path)):
            read_checkpoint(path)
    path.write_bytes(b"")
    with pytest.raises(TrainingError, match="empty"):
        read_checkpoint(path)


class _Exploit:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.marker,))


@pytest.mark.parametrize("how", ["torch.save", "pickle", "pickle-after-magic"])
def test_a_malicious_pickle_never_runs_its_payload(tmp_path: Path, how: str) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / CHECKPOINT_NAME
    evil = {"config": {}, "env_spec": {}, "agent": _Exploit(marker), "optimiser": {}, "counters": {}}
    if how == "torch.save":
        buf = io.BytesIO()
        torch.save(evil, buf)
        path.write_bytes(buf.getvalue())
    elif how == "pickle":
        path.write_bytes(pickle.dumps(evil))
    else:  # a pickle dressed as a format-2 file with a correct hash
        body = pickle.dumps(evil)
        body = struct.pack("<Q", len(body)) + body
        path.write_bytes(f"MATE-CHECKPOINT {FORMAT_VERSION}\nsha256:".encode() + hashlib.sha256(body).hexdigest().encode() + b"\n" + body)
    # the payload does run when unpickled: the test can fail
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps(_Exploit(probe)))
    assert probe.exists()

    with pytest.raises(TrainingError, match=str(path)) as info:
        read_checkpoint(path)
    if how != "pickle-after-magic":
        assert "torch.save pickle" in str(info.value) and "never unpickles" in str(info.value)
    assert not marker.exists()
    with pytest.raises(TrainingError):
        read_checkpoint(tmp_path)  # via the run folder
    assert not marker.exists()


def test_loading_never_calls_an_unpickler(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    save_checkpoint(tmp_path / CHECKPOINT_NAME, _payload())

    def boom(*a: Any, **k: Any) -> Any:
        raise AssertionError("an unpickler was called")

    monkeypatch.setattr(torch, "load", boom)
    monkeypatch.setattr(pickle, "load", boom)
    monkeypatch.setattr(pickle, "loads", boom)
    monkeypatch.setattr(pickle, "Unpickler", boom)
    read_checkpoint(tmp_path)


def test_format_version_is_checked(tmp_path: Path) -> None:
    data = encode_checkpoint(_payload())
    path = tmp_path / CHECKPOINT_NAME
    header = f"MATE-CHECKPOINT {FORMAT_VERSION}\n".encode()
    path.write_bytes(b"MATE-CHECKPOINT 4\n" + data[len(header) :])
    with pytest.raises(TrainingError, match=f"format .4.*reads format {FORMAT_VERSION} only"):
        read_checkpoint(path)
    path.write_bytes(b"something else entirely")
    with pytest.raises(TrainingError, match="not a MATE checkpoint"):
        read_checkpoint(path)


def test_unknown_config_keys_are_a_clear_error(tmp_path: Path) -> None:
    payload = _payload()
    payload["config"]["warp_drive"] = True
    payload["config"]["maa2c"]["flux"] = 1
    save_checkpoint(tmp_path / CHECKPOINT_NAME, payload)
    with pytest.raises(TrainingError, match=r"does not know: maa2c\.flux, warp_drive"):
        load_checkpoint(tmp_path)
    payload = _payload()
    payload["config"] = "not a dict"
    save_checkpoint(tmp_path / CHECKPOINT_NAME, payload)
    with pytest.raises(TrainingError, match="no valid config"):
        load_checkpoint(tmp_path)


def test_missing_required_keys_are_an_error(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / CHECKPOINT_NAME, {"config": TrainConfig().to_dict(), "w": torch.ones(1)})
    with pytest.raises(TrainingError, match="not a MATE training checkpoint.*env_spec"):
        load_checkpoint(tmp_path)


def test_resolve_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match="not found"):
        resolve_checkpoint(tmp_path)
    os.mkfifo(tmp_path / CHECKPOINT_NAME)  # would hang a reader
    with pytest.raises(TrainingError, match="not a regular file"):
        resolve_checkpoint(tmp_path)
    with pytest.raises(TrainingError, match="not a regular file"):
        read_checkpoint(tmp_path / CHECKPOINT_NAME)
    (tmp_path / CHECKPOINT_NAME).unlink()
    save_checkpoint(tmp_path / CHECKPOINT_NAME, _payload())
    assert resolve_checkpoint(tmp_path) == tmp_path / CHECKPOINT_NAME
    assert resolve_checkpoint(tmp_path / CHECKPOINT_NAME) == tmp_path / CHECKPOINT_NAME


def test_a_failed_save_keeps_the_old_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / CHECKPOINT_NAME
    save_checkpoint(path, _payload())
    old = path.read_bytes()

    def full(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ck.atomic_write_bytes.__globals__["os"], "fsync", full)
    with pytest.raises(MateIOError, match="No space left"):
        save_checkpoint(path, {**_payload(), "extra": torch.zeros(100)})
    assert path.read_bytes() == old
    assert [p.name for p in tmp_path.iterdir()] == [CHECKPOINT_NAME]


# ---------------------------------------------------------------------------------------------
# fuzzing (bounded: a few seconds)


def _rehash(body: bytes) -> bytes:
    return f"MATE-CHECKPOINT {FORMAT_VERSION}\nsha256:".encode() + hashlib.sha256(body).hexdigest().encode() + b"\n" + body


def _mutate(rng: random.Random, data: bytes) -> bytes:
    out = bytearray(data)
    kind = rng.randrange(5)
    if kind == 0 and out:  # truncate
        return bytes(out[: rng.randrange(len(out))])
    if kind == 1:  # random bytes overwritten
        for _ in range(rng.randint(1, 8)):
            out[rng.randrange(len(out))] = rng.randrange(256)
    elif kind == 2:  # a run inserted
        pos = rng.randrange(len(out) + 1)
        out[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
    elif kind == 3:  # a run deleted
        pos = rng.randrange(len(out))
        del out[pos : pos + rng.randint(1, 32)]
    else:  # a JSON-significant character swapped
        pos = rng.randrange(len(out))
        out[pos] = rng.choice(b'{}[]",:0123456789-tfn\\')
    return bytes(out)


def test_fuzz_random_edits_are_always_training_errors(tmp_path: Path) -> None:
    data = encode_checkpoint(_payload())
    path = tmp_path / CHECKPOINT_NAME
    rng = random.Random(12)
    for _ in range(300):
        mutated = _mutate(rng, data)
        if mutated == data:
            continue
        path.write_bytes(mutated)
        with pytest.raises(TrainingError):
            read_checkpoint(path)


def test_fuzz_edits_behind_a_valid_hash_never_raise_anything_else() -> None:
    """The parser behind the hash: edited bodies with a recomputed hash give a TrainingError or a
    payload, never another exception (no KeyError, struct.error, MemoryError, crash...)."""
    data = encode_checkpoint(_payload())
    header_len = len(f"MATE-CHECKPOINT {FORMAT_VERSION}\n") + len("sha256:") + 65
    body = data[header_len:]
    (n,) = struct.unpack("<Q", body[:8])
    rng = random.Random(13)
    outcomes = {"error": 0, "loaded": 0}
    for i in range(600):
        if i % 3 == 0:  # edit the JSON structure only
            mutated = _mutate(rng, body[8 : 8 + n])
            new = struct.pack("<Q", len(mutated)) + mutated + body[8 + n :]
        elif i % 3 == 1:  # edit the safetensors blob only
            new = body[: 8 + n] + _mutate(rng, body[8 + n :])
        else:
            new = _mutate(rng, body)
        try:
            decode_checkpoint(_rehash(new), "fuzz.pt")
        except TrainingError as err:
            assert "fuzz.pt" in str(err)
            outcomes["error"] += 1
        else:
            outcomes["loaded"] += 1
    assert outcomes["error"] > 300


def test_oversized_and_device_files_are_refused_before_reading(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / CHECKPOINT_NAME
    save_checkpoint(path, _payload())
    monkeypatch.setattr(ck, "MAX_CHECKPOINT_BYTES", path.stat().st_size - 1)
    with pytest.raises(TrainingError, match="more than any checkpoint"):
        read_checkpoint(path)
    if Path("/dev/zero").exists():  # would be read forever
        link = tmp_path / "zero" / CHECKPOINT_NAME
        link.parent.mkdir()
        link.symlink_to("/dev/zero")
        with pytest.raises(TrainingError, match="not a regular file"):
            read_checkpoint(link.parent)
