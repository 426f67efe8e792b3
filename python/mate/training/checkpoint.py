"""Checkpoint files: plain data and tensors only, hashed, written atomically.

A checkpoint (`checkpoint.pt` in the run folder) holds everything needed to continue a run
bit-exactly: networks, target critics, both optimisers, torch/numpy/Python RNG states, the
training envs' full state, the rollout state carried between updates, counters, and the record of
the run's log files at that moment.

Format 3 (this version) never unpickles anything, so loading a file cannot run code:

    b"MATE-CHECKPOINT 3\\n"
    b"sha256:<64 hex digits>\\n"      SHA-256 of every byte after this line
    <8-byte little-endian length n> <n bytes of UTF-8 JSON: the payload's structure>
    <a safetensors blob: the payload's tensors>

The JSON holds the plain data (dicts, lists, str, int, float, bool, None) and tagged objects for
what JSON lacks: tuples, bytes, dicts with non-string keys, `OrderedDict` (with a module
state_dict's `_metadata`), non-finite floats, numpy arrays and scalars (raw bytes, dtype, shape)
and references to the tensors, which are stored by `safetensors` (raw bytes, so bit-exact). Any
other type is refused at save time, with the path of the offending value in the payload.

The hash is checked before anything is parsed, streaming over the file before it is read into
memory: a flipped bit anywhere in the file is a `TrainingError` naming it, and a damaged file of
any size costs one buffer. A hash proves a file whole, not sound: :func:`load_checkpoint` also
checks the decoded payload against the schema `mate train` writes (:func:`check_payload`: every
section's kind, the counters' types, ranges and consistency, the env spec naming the config's
task, the carried rollout state's shapes), while :func:`read_checkpoint` is the codec alone. Files of formats 1 and 2 (`torch.save` pickles of earlier versions) are
refused with a clear message rather than unpickled.

Writes go through :func:`mate.files.atomic_write_bytes` (temp file in the same folder, fsync,
rename), so an interruption leaves the old or the new checkpoint, never a partial one; a killed
write can leave a `checkpoint.pt.<random>.tmp`, which :func:`mate.files.clean_stale_temps`
removes. The run-folder helpers (:class:`RunLock`, :func:`log_record`, :func:`check_logs`, ...)
live in :mod:`mate.files` and are re-exported here.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import json
import math
import os
import stat
import struct
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mate.config.train import TrainConfig
from mate.errors import CheckpointEncodeError, MateIOError, TrainingError
from mate.files import LOCK_NAME, RunLock, atomic_write_bytes, atomic_write_text, clean_stale_temps
from mate.training.rundir import CHECKPOINT_NAME, SOURCE_NAME, check_logs, log_record, truncate_logs

__all__ = [
    "CHECKPOINT_NAME",
    "FORMAT_VERSION",
    "LOCK_NAME",
    "MAX_CHECKPOINT_BYTES",
    "REQUIRED_KEYS",
    "SOURCE_KEYS",
    "RunLock",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_logs",
    "check_payload",
    "check_source_payload",
    "clean_stale_temps",
    "decode_checkpoint",
    "encode_checkpoint",
    "load_checkpoint",
    "load_trained",
    "log_record",
    "read_checkpoint",
    "resolve_checkpoint",
    "save_checkpoint",
    "source_payload",
    "truncate_logs",
]


FORMAT_VERSION = 3
REQUIRED_KEYS = ("config", "env_spec", "agent", "optimiser", "counters")
"""Keys every training checkpoint's payload has (checked by :func:`load_checkpoint`)."""

_MAGIC = b"MATE-CHECKPOINT "
_HASH_PREFIX = b"sha256:"
_TAG = "__t__"
_MAX_JSON = 1 << 31
_CHUNK = 1 << 20
MAX_CHECKPOINT_BYTES = 1 << 32
"""Largest checkpoint file read (4 GiB; this project's checkpoints are a few MB): checked
before reading, so a wrong path to a huge file fails at once instead of filling memory."""


# ---------------------------------------------------------------------------------------------
# payload <-> JSON + tensors


class _Encoder:
    def __init__(self) -> None:
        self.tensors: dict[str, torch.Tensor] = {}
        self._ids: dict[int, str] = {}
        self._keep: list[Any] = []  # keeps encoded tensors alive so that id() stays unique

    def encode(self, obj: Any, where: str) -> Any:
        # exact types only: a subclass (a namedtuple, a defaultdict, an IntEnum...) would come
        # back as its base type, which resume must not get silently
        t = type(obj)
        if obj is None or t is bool or t is str:
            return obj
        if t is int:
            return obj
        if t is float:
            if math.isfinite(obj):
                return obj
            return {_TAG: "float", "v": repr(obj)}
        if isinstance(obj, torch.Tensor):
            return self._tensor(obj, where)
        if t is list:
            return [self.encode(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        if t is tuple:
            return {_TAG: "tuple", "v": [self.encode(v, f"{where}[{i}]") for i, v in enumerate(obj)]}
        if t is torch.Size:
            return {_TAG: "size", "v": [int(v) for v in obj]}
        if t is dict:
            if all(type(k) is str for k in obj) and _TAG not in obj:
                return {k: self.encode(v, f"{where}[{k!r}]") for k, v in obj.items()}
            return {_TAG: "dict", "v": self._items(obj, where)}
        if t is OrderedDict:
            out: dict[str, Any] = {_TAG: "odict", "v": self._items(obj, where)}
            meta = getattr(obj, "_metadata", None)
            if meta is not None:  # nn.Module.state_dict() versions, read by load_state_dict
                out["meta"] = self.encode(meta, f"{where}._metadata")
            return out
        if t is bytes or t is bytearray:
            return {_TAG: t.__name__, "v": base64.b64encode(obj).decode("ascii")}
        if t is np.ndarray:
            if obj.dtype.hasobject or obj.dtype.fields is not None:
                raise CheckpointEncodeError(f"checkpoint payload{where}: numpy arrays of dtype {obj.dtype} cannot be stored")
            arr = obj if obj.flags.c_contiguous else obj.copy(order="C")  # (ascontiguousarray makes 0-d arrays 1-d)
            return {_TAG: "ndarray", "dtype": arr.dtype.str, "shape": list(arr.shape), "v": base64.b64encode(arr.tobytes()).decode("ascii")}
        if isinstance(obj, np.generic) and type(obj).__module__ == "numpy" and not obj.dtype.hasobject:
            return {_TAG: "npscalar", "dtype": obj.dtype.str, "v": base64.b64encode(obj.tobytes()).decode("ascii")}
        raise CheckpointEncodeError(
            f"checkpoint payload{where}: cannot store a {t.__module__}.{t.__qualname__}; checkpoints hold tensors, "
            "numpy arrays and plain data (dict, list, tuple, str, int, float, bool, None, bytes) only"
        )

    def _items(self, obj: dict[Any, Any], where: str) -> list[list[Any]]:
        return [[self.encode(k, f"{where}.key({k!r})"), self.encode(v, f"{where}[{k!r}]")] for k, v in obj.items()]

    def _tensor(self, obj: torch.Tensor, where: str) -> dict[str, Any]:
        if type(obj) not in (torch.Tensor, torch.nn.Parameter):
            raise CheckpointEncodeError(f"checkpoint payload{where}: tensor subclass {type(obj).__qualname__} cannot be stored")
        if obj.layout != torch.strided or obj.is_quantized or obj.is_meta:
            raise CheckpointEncodeError(f"checkpoint payload{where}: only dense tensors can be stored (got layout {obj.layout})")
        key = self._ids.get(id(obj))
        if key is None:  # the same tensor object twice: stored once, one object again on load
            key = f"t{len(self.tensors)}"
            self._ids[id(obj)] = key
            self._keep.append(obj)
            # own contiguous storage per tensor: safetensors refuses tensors that share memory
            self.tensors[key] = obj.detach().resolve_conj().resolve_neg().to("cpu").clone(memory_format=torch.contiguous_format)
        out: dict[str, Any] = {_TAG: "tensor", "k": key}
        if obj.requires_grad:
            out["grad"] = True
        if type(obj) is torch.nn.Parameter:
            out["param"] = True
        return out


class _Decoder:
    def __init__(self, tensors: dict[str, torch.Tensor], path: Path):
        self.tensors = tensors
        self.path = path
        self.used: set[str] = set()
        self._made: dict[tuple[str, bool, bool], torch.Tensor] = {}

    def fail(self, what: str) -> TrainingError:
        return TrainingError(f"corrupt checkpoint {self.path}: {what}")

    def decode(self, obj: Any) -> Any:
        if obj is None or isinstance(obj, bool | str | int | float):
            return obj
        if isinstance(obj, list):
            return [self.decode(v) for v in obj]
        if not isinstance(obj, dict):
            raise self.fail(f"unexpected JSON value {type(obj).__name__}")
        tag = obj.get(_TAG)
        if tag is None:
            return {k: self.decode(v) for k, v in obj.items()}
        try:
            return self._tagged(tag, obj)
        except TrainingError:
            raise
        except (KeyError, TypeError, ValueError, OverflowError) as err:
            raise self.fail(f"malformed {tag!r} entry ({type(err).__name__}: {err})") from None

    def _pairs(self, obj: dict[str, Any]) -> list[tuple[Any, Any]]:
        pairs = []
        for item in obj["v"]:
            if not isinstance(item, list) or len(item) != 2:
                raise self.fail("malformed dict entry")
            key = self.decode(item[0])
            try:
                hash(key)
            except TypeError:
                raise self.fail(f"unhashable dict key of type {type(key).__name__}") from None
            pairs.append((key, self.decode(item[1])))
        return pairs

    def _tagged(self, tag: Any, obj: dict[str, Any]) -> Any:
        if tag == "float":
            value = float(obj["v"])
            if math.isfinite(value):
                raise self.fail("a tagged float that is finite")
            return value
        if tag == "tuple":
            return tuple(self.decode(v) for v in obj["v"])
        if tag == "size":
            return torch.Size(int(v) for v in obj["v"])
        if tag == "dict":
            return dict(self._pairs(obj))
        if tag == "odict":
            out = OrderedDict(self._pairs(obj))
            if "meta" in obj:
                out._metadata = self.decode(obj["meta"])  # type: ignore[attr-defined]
            return out
        if tag in ("bytes", "bytearray"):
            raw = base64.b64decode(obj["v"], validate=True)
            return raw if tag == "bytes" else bytearray(raw)
        if tag in ("ndarray", "npscalar"):
            dtype = np.dtype(str(obj["dtype"]))
            if dtype.hasobject or dtype.fields is not None:
                raise self.fail(f"numpy dtype {dtype} is not allowed")
            raw = base64.b64decode(obj["v"], validate=True)
            if tag == "npscalar":
                if len(raw) != dtype.itemsize:
                    raise self.fail("numpy scalar of the wrong size")
                return np.frombuffer(raw, dtype=dtype)[0].copy()
            shape = tuple(int(s) for s in obj["shape"])
            if any(s < 0 for s in shape) or math.prod(shape) * dtype.itemsize != len(raw):
                raise self.fail(f"numpy array of shape {shape} and dtype {dtype} does not match its {len(raw)} bytes")
            return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()
        if tag == "tensor":
            key = obj["k"]
            if not isinstance(key, str) or key not in self.tensors:
                raise self.fail(f"reference to a missing tensor {key!r}")
            self.used.add(key)
            grad, param = bool(obj.get("grad", False)), bool(obj.get("param", False))
            made = self._made.get((key, grad, param))
            if made is None:
                t = self.tensors[key]
                made = torch.nn.Parameter(t, requires_grad=grad) if param else t.requires_grad_(grad) if grad else t
                self._made[(key, grad, param)] = made
            return made
        raise self.fail(f"unknown entry type {tag!r}")


def encode_checkpoint(payload: dict[str, Any]) -> bytes:
    """The bytes of a format-3 checkpoint of `payload` (see the module docstring)."""
    from safetensors.torch import save as st_save

    if type(payload) is not dict:
        raise CheckpointEncodeError(f"a checkpoint payload must be a dict, not {type(payload).__name__}")
    enc = _Encoder()
    tree = enc.encode(payload, "")
    structure = json.dumps(tree, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode("utf-8")
    blob = st_save(enc.tensors) if enc.tensors else b""
    body = struct.pack("<Q", len(structure)) + structure + blob
    return _MAGIC + str(FORMAT_VERSION).encode() + b"\n" + _HASH_PREFIX + hashlib.sha256(body).hexdigest().encode() + b"\n" + body


def _format_error(path: Path, head: bytes) -> TrainingError:
    if head.startswith(b"PK\x03\x04") or head[:1] == b"\x80":
        return TrainingError(
            f"checkpoint {path} is a torch.save pickle (format 1 or 2, written by an earlier version of mate); this version reads "
            f"format {FORMAT_VERSION} only and never unpickles files, since unpickling can run code. "
            "Train the run again with this version, or load it with the version that wrote it"
        )
    if head.startswith(_MAGIC):
        version = head[len(_MAGIC) :].split(b"\n", 1)[0][:16].decode("ascii", "replace")
        return TrainingError(f"checkpoint {path} has format {version!r}; this version of mate reads format {FORMAT_VERSION} only")
    if not head:
        return TrainingError(f"corrupt checkpoint {path}: the file is empty")
    return TrainingError(f"corrupt checkpoint {path}: not a MATE checkpoint file")


def decode_checkpoint(data: bytes, path: str | Path = "<bytes>") -> dict[str, Any]:
    """The payload of format-3 checkpoint bytes; the hash is checked before anything is parsed."""
    from safetensors import SafetensorError
    from safetensors.torch import load as st_load

    path = Path(path)
    header = _MAGIC + str(FORMAT_VERSION).encode() + b"\n"
    if not data.startswith(header):
        raise _format_error(path, data[:64])
    rest = memoryview(data)[len(header) :]  # views, not copies: a checkpoint is held once
    if (
        rest[: len(_HASH_PREFIX)] != _HASH_PREFIX
        or len(rest) < len(_HASH_PREFIX) + 65
        or rest[len(_HASH_PREFIX) + 64 : len(_HASH_PREFIX) + 65] != b"\n"
    ):
        raise TrainingError(f"corrupt checkpoint {path}: its hash line is damaged")
    expected = rest[len(_HASH_PREFIX) : len(_HASH_PREFIX) + 64]
    body = rest[len(_HASH_PREFIX) + 65 :]
    if hashlib.sha256(body).hexdigest().encode() != expected:
        raise TrainingError(
            f"corrupt checkpoint {path}: its content does not match its SHA-256 (the file was damaged or edited); "
            "restore it from a backup or start the run again"
        )
    if len(body) < 8:
        raise TrainingError(f"corrupt checkpoint {path}: truncated")
    (n,) = struct.unpack("<Q", body[:8])
    if n > min(len(body) - 8, _MAX_JSON):
        raise TrainingError(f"corrupt checkpoint {path}: its structure length {n} exceeds the file")
    try:
        tree = json.loads(bytes(body[8 : 8 + n]).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise TrainingError(f"corrupt checkpoint {path}: its structure is not valid JSON ({err})") from None
    blob = body[8 + n :]
    try:
        tensors = st_load(bytes(blob)) if len(blob) else {}
    except (SafetensorError, ValueError, RuntimeError, TypeError, OverflowError) as err:
        raise TrainingError(f"corrupt checkpoint {path}: its tensors cannot be read ({err})") from None
    dec = _Decoder(tensors, path)
    try:
        payload = dec.decode(tree)
    except RecursionError:
        raise TrainingError(f"corrupt checkpoint {path}: its structure is nested too deeply") from None
    if set(tensors) - dec.used:
        raise TrainingError(f"corrupt checkpoint {path}: it holds tensors its structure does not use")
    if not isinstance(payload, dict):
        raise TrainingError(f"corrupt checkpoint {path}: its payload is not a dict")
    return payload


# ---------------------------------------------------------------------------------------------
# files


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """Write `payload` to `path` atomically (temp file in the same folder, fsync, rename).

    Raises `CheckpointEncodeError` (a `TrainingError`) for a value that a checkpoint cannot hold,
    `MateIOError` when the file cannot be written (the old checkpoint is then untouched).
    """
    path = Path(path)
    data = encode_checkpoint(payload)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise MateIOError(f"cannot create the folder of checkpoint {path}: {err.strerror or err}") from None
    atomic_write_bytes(path, data)


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or the `checkpoint.pt` inside a run folder."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.exists():
        raise TrainingError(f"checkpoint not found: {path}")
    if not path.is_file():
        raise TrainingError(f"checkpoint {path} is not a regular file")
    return path


def _unknown_keys(cls: type, data: dict[str, Any], prefix: str = "") -> list[str]:
    """Keys of `data` that no field of the dataclass `cls` (recursively) has."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out = []
    for key, value in data.items():
        field = fields.get(key)
        if field is None:
            out.append(prefix + str(key))
            continue
        if isinstance(value, dict) and field.default_factory is not dataclasses.MISSING:
            default = field.default_factory()
            if dataclasses.is_dataclass(default):
                out += _unknown_keys(type(default), value, f"{prefix}{key}.")
    return out


def check_config(config: Any, path: str | Path) -> TrainConfig:
    """The checkpoint's config as a `TrainConfig`; unknown or malformed settings: a clear error."""
    if not isinstance(config, dict):
        raise TrainingError(f"checkpoint {path} holds no valid config (a {type(config).__name__})")
    unknown = _unknown_keys(TrainConfig, config)
    if unknown:
        raise TrainingError(
            f"checkpoint {path} holds settings this version of mate does not know: {', '.join(unknown)}; "
            "it was written by another version (or edited)"
        )
    try:
        return TrainConfig.from_dict(config)
    except TrainingError as err:
        raise TrainingError(f"checkpoint {path} holds an invalid config: {err}") from None
    except (TypeError, ValueError, KeyError) as err:
        raise TrainingError(f"checkpoint {path} holds a config this version of mate cannot read ({err})") from None


def _check_hash_streaming(f: Any, path: Path) -> None:
    """Check the SHA-256 of an open checkpoint file chunk by chunk, before the whole file is
    read into memory: a damaged or foreign file of any size costs one buffer, not its size.
    A file whose first lines are not a checkpoint's is left to `decode_checkpoint`'s message."""
    head = f.read(len(_MAGIC) + len(str(FORMAT_VERSION)) + 1 + len(_HASH_PREFIX) + 65)
    header = _MAGIC + str(FORMAT_VERSION).encode() + b"\n"
    line = head[len(header) :]
    if not head.startswith(header) or not line.startswith(_HASH_PREFIX) or line[-1:] != b"\n":
        decode_checkpoint(head, path)  # raises the format error naming what the file is
        return
    h = hashlib.sha256()
    while chunk := f.read(_CHUNK):
        h.update(chunk)
    if h.hexdigest().encode() != line[len(_HASH_PREFIX) : len(_HASH_PREFIX) + 64]:
        raise TrainingError(
            f"corrupt checkpoint {path}: its content does not match its SHA-256 (the file was damaged or edited); "
            "restore it from a backup or start the run again"
        )


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and decode any checkpoint file (the codec alone, no schema): a missing, damaged,
    old-format or foreign file raises `TrainingError` naming it. Never unpickles: reading
    cannot run code."""
    path = resolve_checkpoint(path)
    try:
        with open(path, "rb") as f:
            st = os.fstat(f.fileno())
            if not stat.S_ISREG(st.st_mode):
                raise TrainingError(f"checkpoint {path} is not a regular file")
            if st.st_size > MAX_CHECKPOINT_BYTES:
                raise TrainingError(
                    f"checkpoint {path} is {st.st_size:,} bytes, more than any checkpoint of mate ({MAX_CHECKPOINT_BYTES:,}); is it the right file?"
                )
            _check_hash_streaming(f, path)
            f.seek(0)
            data = f.read(st.st_size + 1)  # not MAX_CHECKPOINT_BYTES + 1: read(n) allocates n bytes up front
    except OSError as err:
        raise TrainingError(f"cannot read checkpoint {path}: {err.strerror or err}") from None
    return decode_checkpoint(data, path)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a training checkpoint (`read_checkpoint`) and check its payload against the schema
    `mate train` writes (`check_payload`); whatever fails raises `TrainingError` naming it."""
    path = resolve_checkpoint(path)
    return _checked_checkpoint(read_checkpoint(path), path)


def _checked_checkpoint(payload: dict[str, Any], path: Path) -> dict[str, Any]:
    """`payload` of the training checkpoint `path`, once it has every required section and
    passes :func:`check_payload`."""
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise TrainingError(f"checkpoint {path} is not a MATE training checkpoint (it lacks {', '.join(missing)})")
    check_payload(payload, path)
    return payload


# ---------------------------------------------------------------------------------------------
# a finished run's trained weights (`source.pt`)

TRAINED_KIND = "trained-weights"
"""The `kind` of a trained-weights payload (a full checkpoint has none)."""
SOURCE_KEYS = frozenset({"kind", "config", "env_spec", "agent", "mate", "optimiser", "summary"})
"""The sections of a trained-weights payload: what a fine-tuning run reads of its source."""


def source_payload(payload: dict[str, Any]) -> dict[str, Any]:
    """The trained-weights payload of a finished run's final checkpoint payload: its config,
    env spec, networks (actors, critics, target critics; MATE's encoders, decoder and mixer) and
    summary, plus the MAA2C optimiser state when its profile restores that in fine-tuning
    (`finetune_load_optimiser`, the `reference` profile). No RNG, env or rollout state: it cannot
    be continued, only fine-tuned from or exported."""
    cfg = TrainConfig.from_dict(payload["config"])
    out: dict[str, Any] = {"kind": TRAINED_KIND, **{k: payload[k] for k in ("config", "env_spec", "agent") if k in payload}}
    for key in ("mate", "summary"):
        if payload.get(key) is not None:
            out[key] = payload[key]
    if cfg.profile_settings.finetune_load_optimiser:
        out["optimiser"] = payload["optimiser"]
    return out


def check_source_payload(payload: dict[str, Any], path: str | Path = "<payload>") -> TrainConfig:
    """Check a decoded trained-weights payload (:func:`source_payload`); returns its config."""
    schema = _Schema(path, "trained-weights file")
    missing = [k for k in ("kind", "config", "env_spec", "agent", "summary") if k not in payload]
    if missing:
        raise schema.bad(f"it lacks {', '.join(missing)}")
    if payload["kind"] != TRAINED_KIND:
        raise schema.bad(f"its kind is {payload['kind']!r}, expected {TRAINED_KIND!r}")
    return schema.weights(payload, SOURCE_KEYS, optimiser_required=False)


def load_trained(path: str | Path) -> dict[str, Any]:
    """A finished run's weights: from a checkpoint file, a trained-weights file (`source.pt`),
    or a run folder (its `checkpoint.pt`, else its `source.pt`: a record restored without the
    checkpoint). The payload is checked against its schema; a trained-weights payload lacks the
    RNG, env, rollout and counter sections (and the optimiser unless its profile loads it)."""
    given = Path(path)
    if given.is_dir() and not (given / CHECKPOINT_NAME).exists() and (given / SOURCE_NAME).exists():
        given = given / SOURCE_NAME
    resolved = resolve_checkpoint(given)
    payload = read_checkpoint(resolved)
    if "kind" in payload:  # a full checkpoint has no kind
        check_source_payload(payload, resolved)
        return payload
    return _checked_checkpoint(payload, resolved)


# ---------------------------------------------------------------------------------------------
# the payload's schema

PAYLOAD_KEYS = frozenset({*REQUIRED_KEYS, "mate", "mate_optimiser", "mate_frozen", "rng", "env", "rollout", "logs", "summary"})
"""Every section a training checkpoint's payload may hold (`resume.checkpoint_payload` and the
final summary); any other is refused."""


def _check_torch_rng(state: Any) -> None:
    if not isinstance(state, torch.Tensor):
        raise TypeError(f"a {type(state).__name__}, not a tensor")
    torch.Generator().set_state(state)


def _check_numpy_rng(state: Any) -> None:
    np.random.RandomState().set_state(state)


def _check_python_rng(state: Any) -> None:
    import random

    random.Random().setstate(state)


_RNG_CHECKS = {"torch": _check_torch_rng, "numpy": _check_numpy_rng, "python": _check_python_rng}
"""Each random stream's state tried on a fresh generator of its kind (nothing global changes)."""


class _Schema:
    """The checks of a decoded payload shared by the full checkpoint and the trained-weights file."""

    def __init__(self, path: str | Path, what: str):
        self.path, self.what = path, what

    def bad(self, what: str) -> TrainingError:
        return TrainingError(f"checkpoint {self.path} is not a sound {self.what}: {what}")

    @staticmethod
    def is_int(v: Any, low: int = 0, high: int | None = None) -> bool:
        from mate.config.train import MAX_STEPS

        return isinstance(v, int) and not isinstance(v, bool) and low <= v <= (MAX_STEPS if high is None else high)

    def kind(self, name: str, value: Any, want: type | tuple[type, ...], optional: bool = False) -> None:
        if (value is None and optional) or isinstance(value, want):
            return
        names = want.__name__ if isinstance(want, type) else " or ".join(t.__name__ for t in want)
        raise self.bad(f"{name} is a {type(value).__name__}, expected {names}{' or None' if optional else ''}")

    def weights(self, payload: dict[str, Any], sections: frozenset[str], optimiser_required: bool) -> TrainConfig:
        """The config (valid), no section outside `sections`, the env spec naming the config's
        task, the networks as finite tensors (MATE's exactly when the algorithm has them), the
        optimiser state where there is one."""
        bad, kind = self.bad, self.kind
        cfg = check_config(payload["config"], self.path)
        try:
            cfg.validate()
        except TrainingError as err:
            raise bad(f"its config is invalid ({err})") from None
        unknown = sorted(str(k) for k in payload if k not in sections)
        if unknown:
            raise bad(f"it holds sections mate train does not write: {', '.join(unknown)}")
        spec = payload["env_spec"]
        kind("env_spec", spec, dict)
        if spec.get("task") != cfg.task:
            raise bad(f"env_spec names task {spec.get('task')!r}, its config {cfg.task!r}")
        for key in ("n_agents", "obs_dim", "n_actions"):
            if not self.is_int(spec.get(key), 1, 1 << 31):
                raise bad(f"env_spec.{key} is {spec.get(key)!r}, expected a positive int")
        for name in ("agent", "mate"):
            section = payload.get(name)
            kind(name, section, dict, optional=name == "mate")
            if section is not None and not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in section.items()):
                raise bad(f"{name} is not a mapping of parameter names to tensors")
            for key, t in (section or {}).items():
                if t.is_floating_point() and not bool(torch.isfinite(t).all()):
                    raise bad(f"{name}.{key} holds non-finite values (NaN or +-inf)")
        if (payload.get("mate") is None) == cfg.uses_mate:
            raise bad(f"its config's algorithm is {cfg.algorithm} but it {'lacks' if cfg.uses_mate else 'holds'} MATE weights")
        if optimiser_required or payload.get("optimiser") is not None:
            kind("optimiser", payload.get("optimiser"), dict)
            if not isinstance(payload["optimiser"].get("state"), dict) or not isinstance(payload["optimiser"].get("param_groups"), list):
                raise bad("optimiser is not an optimiser state (state, param_groups)")
        kind("summary", payload.get("summary"), dict, optional=True)
        return cfg


def check_payload(payload: dict[str, Any], path: str | Path = "<payload>") -> TrainConfig:
    """Check a decoded training checkpoint against the schema that `mate train` writes: every
    section of the right kind, the counters of the right types, ranges and consistency with the
    config, the env spec naming the config's task, the carried rollout state of the config's
    shapes. A hash proves only that a file is whole, not that whoever hashed it wrote a sound
    payload; this is what keeps a crafted or foreign payload from reaching the loop or an export.
    Returns the config."""
    from mate.training.state import RunState

    schema = _Schema(path, "training checkpoint")
    bad, kind, is_int = schema.bad, schema.kind, schema.is_int
    cfg = schema.weights(payload, PAYLOAD_KEYS, optimiser_required=True)
    spec = payload["env_spec"]
    kind("mate_optimiser", payload.get("mate_optimiser"), dict, optional=True)
    kind("mate_frozen", payload.get("mate_frozen", False), bool)

    counters = payload["counters"]
    kind("counters", counters, dict)
    types = {"recent": list, "last_eval": dict, "finished": bool}
    for f in dataclasses.fields(RunState):
        if not f.metadata.get("saved", True):
            continue
        if f.name not in counters:
            raise bad(f"counters lack {f.name!r}")
        v = counters[f.name]
        if f.name in types:
            kind(f"counters.{f.name}", v, types[f.name])
        elif not is_int(v, -1 if f.name == "last_eval_step" else 0, 1 << 62):
            raise bad(f"counters.{f.name} is {v!r}, expected a non-negative int")
    if not all(isinstance(r, int | float) and not isinstance(r, bool) for r in counters["recent"]):
        raise bad("counters.recent holds something other than numbers")
    per_update = cfg.maa2c.num_envs * cfg.maa2c.n_steps
    if counters["global_step"] != counters["updates"] * per_update:
        raise bad(
            f"counters.global_step {counters['global_step']} is not updates x {per_update} steps per update ({counters['updates']} updates)"
        )
    if counters["global_step"] > cfg.total_steps:
        raise bad(f"counters.global_step {counters['global_step']} is past its budget of {cfg.total_steps} steps")

    for name, keys in (
        ("rng", ("torch", "numpy", "python")),
        ("env", ("train", "rng")),
        ("rollout", ("obs", "actor_hidden", "prev_done", "embedding")),
        ("logs", ("sizes", "sha256")),
    ):
        section = payload.get(name)
        kind(name, section, dict)
        assert isinstance(section, dict)
        lacking = [k for k in keys if k not in section]
        if lacking:
            raise bad(f"{name} lacks {', '.join(lacking)}")
    e, n, d, h = cfg.maa2c.num_envs, spec["n_agents"], spec["obs_dim"], cfg.maa2c.actor_hidden
    train_states = payload["env"]["train"]
    if not isinstance(train_states, list) or len(train_states) != e or not all(isinstance(x, dict) for x in train_states):
        got = f"{len(train_states)} entries" if isinstance(train_states, list) else f"a {type(train_states).__name__}"
        raise bad(f"env.train is {got}, expected the states of its config's {e} training envs")
    emb = payload["rollout"]["embedding"]
    if not isinstance(emb, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in emb.items()):
        raise bad("rollout.embedding is not a mapping of names to tensors")
    for key, check in _RNG_CHECKS.items():
        try:
            check(payload["rng"][key])
        except (TypeError, ValueError, IndexError, KeyError, RuntimeError, OverflowError) as err:
            raise bad(f"rng.{key} is not a {key} random state ({str(err).splitlines()[0] if str(err) else type(err).__name__})") from None
    for key, want in (("obs", (e, n, d)), ("actor_hidden", (n, e, h)), ("prev_done", (e,))):
        t = payload["rollout"][key]
        if not isinstance(t, torch.Tensor) or tuple(t.shape) != want:
            shape = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
            raise bad(f"rollout.{key} is {shape}, expected a tensor of shape {want}")
    return cfg
