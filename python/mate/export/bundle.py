"""The team-bundle contract, and reading and sealing bundles: no torch, no onnx.

The contract's machine-readable half, `models/contract.json` (format name and version, file
names, metadata keys, opsets, and per model role the input and output tensors), is compiled into
both the Rust runtime and `mate._core`, and read here through `mate._core.bundle_contract()`:
the two languages read one file instead of restating it. `models/README.md` is its prose.

Format 2 (written now): `manifest.json` holds no model hashes; beside it `SHA256SUMS` lists every
model file's SHA-256 (sha256sum's text format), and every model carries the SHA-256 of the
manifest file's exact bytes (`mate.manifest_sha256`). So the manifest hash is a hash of a file,
not of a canonical JSON printing that each language would have to re-implement. Format 1
bundles (model hashes inside the manifest) are still read.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import stat
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from mate import _core
from mate.errors import ExportError
from mate.files import LOCK_NAME

__all__ = [
    "BUNDLE_FORMAT",
    "CHECKSUMS_NAME",
    "DEFAULT_OPSET",
    "EXPORT_OPSETS",
    "FORMAT_NAME",
    "MANIFEST_NAME",
    "MAX_MANIFEST_BYTES",
    "MAX_MODEL_BYTES",
    "METADATA_KEYS",
    "READABLE_FORMATS",
    "TeamBundle",
    "checksums_text",
    "contract",
    "load_manifest",
    "manifest_bytes",
    "parse_checksums",
    "read_manifest",
    "replaceable_bundle_files",
    "role_tensors",
    "sha256_bytes",
    "sha256_file",
]


@cache
def contract() -> dict[str, Any]:
    """`models/contract.json`, as compiled into `mate._core`."""
    return dict(json.loads(_core.bundle_contract()))


_C = contract()
FORMAT_NAME: str = _C["format"]
BUNDLE_FORMAT: int = _C["format_version"]
"""The bundle format `mate export` writes; bumped on any incompatible change."""
READABLE_FORMATS: tuple[int, ...] = tuple(_C["readable_format_versions"])
MANIFEST_NAME: str = _C["manifest_file"]
CHECKSUMS_NAME: str = _C["checksums_file"]
METADATA_KEYS: tuple[str, ...] = tuple(_C["metadata_keys"])
"""The `metadata_props` keys of every exported model (`mate.agent` only on per-agent models)."""
DEFAULT_OPSET: int = _C["opsets"]["export_default"]
EXPORT_OPSETS = range(_C["opsets"]["export"][0], _C["opsets"]["export"][1] + 1)
"""ONNX opsets `mate export` writes. Below 9 the TorchScript exporter turns the weights into graph
inputs (which the contract forbids); above 21 the Rust runtime's native backend stops."""
del _C

_LINE = re.compile(r"([0-9a-f]{64})  ([^/\x00\n]+)")


def role_tensors(role: str, sizes: dict[str, int]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The manifest entries (`name`, `shape`, `dtype`) of a model's inputs and outputs.

    `sizes` maps the contract's size names (`n_agents`, `obs_dim`, ... : its `sizes` table) to
    numbers; a tensor marked `absent_when_zero` is left out when that size is 0 (the policy's
    `task_embedding` under MAA2C).
    """
    c = contract()
    if role not in c["tensors"]:
        raise ExportError(f"unknown model role {role!r}; the contract's roles: {', '.join(c['tensors'])}")
    symbol = {sym: sizes[key] for sym, key in c["sizes"].items() if key in sizes}

    def dims(shape: list[str | int]) -> list[str | int]:
        return [d if isinstance(d, int) or d == c["batch_dim"] else symbol[d] for d in shape]

    def entries(specs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        out = []
        for t in specs:
            if "absent_when_zero" in t and symbol[t["absent_when_zero"]] == 0:
                continue
            out.append({"name": t["name"], "shape": dims(t["shape"]), "dtype": c["dtype"]})
        return out

    spec = c["tensors"][role]
    return entries(spec["inputs"]), entries(spec["outputs"])


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def manifest_bytes(manifest: dict[str, Any]) -> bytes:
    """The bytes of `manifest.json` (the manifest hash is the SHA-256 of exactly these)."""
    return (json.dumps(manifest, indent=2, sort_keys=False, allow_nan=False) + "\n").encode("utf-8")


def checksums_text(hashes: dict[str, str]) -> str:
    """`SHA256SUMS`: `<hex>  <file>` per model file, sorted by file name."""
    return "".join(f"{hashes[name]}  {name}\n" for name in sorted(hashes))


def parse_checksums(text: str, where: Path) -> dict[str, str]:
    """File name -> SHA-256 from a `SHA256SUMS` text; strict (the Rust reader's rules)."""
    out: dict[str, str] = {}
    if text and not text.endswith("\n"):
        raise ExportError(f"{where}: line {text.count(chr(10)) + 1}: the last line does not end with a newline")
    for number, line in enumerate(text.split("\n")[:-1], start=1):
        m = _LINE.fullmatch(line)
        if m is None:
            raise ExportError(f"{where}: line {number} is not '<64 lowercase hex>  <file name>': {line[:80]!r}")
        if m.group(2) in out:
            raise ExportError(f"{where}: line {number} lists {m.group(2)} a second time")
        out[m.group(2)] = m.group(1)
    return out


@dataclass
class TeamBundle:
    """A loaded (or just written) bundle: its folder and manifest."""

    path: Path
    manifest: dict[str, Any]
    hashes: dict[str, str] = field(default_factory=dict)
    """Model file name -> SHA-256 (from `SHA256SUMS`, or a format-1 manifest), verified."""

    def file(self, name: str) -> Path:
        return self.path / name

    def models(self, role: str) -> list[dict[str, Any]]:
        return [m for m in self.manifest["models"] if m["role"] == role]


MAX_MANIFEST_BYTES = 16 << 20
"""The largest manifest or SHA256SUMS file a bundle may hold (mate-runtime's MAX_MANIFEST_BYTES)."""
MAX_MODEL_BYTES = 256 << 20
"""The largest model file a bundle may hold (mate-runtime's MAX_MODEL_BYTES)."""


def _open_bundle_file(folder: Path, name: str, cap: int, what: str) -> tuple[int, int]:
    """(fd, size) of the bundle file `name`, which must be a regular file directly in `folder`
    (not a link: a bundle is the files in its folder, as mate-runtime reads it) of at most `cap`
    bytes. Opened without following links and without blocking, so a FIFO or a device is refused
    at once instead of read."""
    p = folder / name
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise ExportError(f"{p}: missing (the {what} of the bundle {folder})") from None
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise ExportError(f"{p} is a symbolic link; a bundle's files must be regular files in its folder") from None
        raise ExportError(f"cannot read {p}: {err.strerror or err}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise ExportError(f"{p} is not a regular file (the {what} of a bundle must be one)")
    if st.st_size > cap:
        os.close(fd)
        raise ExportError(f"{p} is {st.st_size} bytes, over the {cap}-byte limit of a bundle's {what}")
    return fd, st.st_size


def _read_bundle_file(folder: Path, name: str, what: str) -> bytes:
    fd, _ = _open_bundle_file(folder, name, MAX_MANIFEST_BYTES, what)
    with os.fdopen(fd, "rb") as f:
        data = f.read(MAX_MANIFEST_BYTES + 1)
    if len(data) > MAX_MANIFEST_BYTES:
        raise ExportError(f"{folder / name} grew past the {MAX_MANIFEST_BYTES}-byte limit of a bundle's {what} while it was read")
    return data


def _hash_bundle_file(folder: Path, name: str) -> str:
    fd, _ = _open_bundle_file(folder, name, MAX_MODEL_BYTES, "model file")
    h, total = hashlib.sha256(), 0
    with os.fdopen(fd, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            total += len(chunk)
            if total > MAX_MODEL_BYTES:
                raise ExportError(f"{folder / name} grew past the {MAX_MODEL_BYTES}-byte limit of a model file while it was read")
            h.update(chunk)
    return h.hexdigest()


def read_manifest(path: str | Path) -> dict[str, Any]:
    """A bundle folder's manifest as a dict, read like `load_manifest` reads it (a regular file
    of at most MAX_MANIFEST_BYTES, never a link, FIFO or device), without checking hashes or the
    contract; an `ExportError` when it is missing, unreadable, not JSON or not a JSON object."""
    path = Path(path)
    man_path = path / MANIFEST_NAME
    try:
        raw = _read_bundle_file(path, MANIFEST_NAME, "manifest")
    except ExportError as err:
        if not man_path.exists() and not man_path.is_symlink():
            raise ExportError(f"{man_path}: no manifest; is {path} a team bundle?") from None
        raise err from None
    try:
        manifest = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
        raise ExportError(f"{man_path}: not valid JSON: {err}") from None
    if not isinstance(manifest, dict):
        raise ExportError(f"{man_path}: a manifest is a JSON object, this is a {type(manifest).__name__}")
    return manifest


def load_manifest(path: str | Path) -> TeamBundle:
    """Read a bundle's manifest and verify every model file's SHA-256 (format 1 or 2).

    Every file read is a regular file in the folder under a size cap (`MAX_MANIFEST_BYTES`,
    `MAX_MODEL_BYTES`), never a link, FIFO or device; a manifest whose model list is not a list
    of plain file names is refused. The contract (shapes, task, sizes) is not checked here:
    mate-runtime checks it when the models load."""
    path = Path(path)
    man_path = path / MANIFEST_NAME
    manifest = read_manifest(path)
    version = manifest.get("format_version")
    if version not in READABLE_FORMATS or type(version) is not int:
        raise ExportError(f"{man_path}: bundle format {version!r}; this version reads {', '.join(map(str, READABLE_FORMATS))}")
    models = manifest.get("models")
    if not isinstance(models, list) or not all(isinstance(m, dict) and _plain_file_name(m.get("file")) for m in models):
        raise ExportError(f"{man_path}: 'models' must be a list of models, each with a 'file' directly in the bundle folder")
    files = [m["file"] for m in models]
    if len(set(files)) != len(files):
        raise ExportError(f"{man_path}: a model file is listed twice")
    if version == 1:
        expected = {m["file"]: m.get("sha256") for m in models}
        if not all(isinstance(v, str) for v in expected.values()):
            raise ExportError(f"{man_path}: a format-1 manifest gives every model's 'sha256'")
    else:
        sums = path / CHECKSUMS_NAME
        try:
            text = _read_bundle_file(path, CHECKSUMS_NAME, "checksum file").decode("utf-8")
        except UnicodeDecodeError:
            raise ExportError(f"{sums}: not UTF-8 text") from None
        except ExportError as err:
            if not sums.exists() and not sums.is_symlink():
                raise ExportError(f"{sums}: missing; a format-{version} bundle lists its model hashes there") from None
            raise err from None
        expected = parse_checksums(text, sums)
        if set(expected) != set(files):
            raise ExportError(f"{sums}: lists {sorted(expected)}, the manifest's models are {sorted(files)}")
    for name in files:
        digest = _hash_bundle_file(path, name)
        if digest != expected[name]:
            raise ExportError(f"{path / name}: SHA-256 {digest} does not match the recorded {expected[name]}")
    return TeamBundle(path, manifest, expected)


def _plain_file_name(name: object) -> bool:
    """A file name directly in the folder (what a manifest's `file` must be)."""
    return isinstance(name, str) and name not in ("", ".", "..") and not any(c in name for c in "/\\\x00\n")


def replaceable_bundle_files(folder: str | Path) -> list[str]:
    """The file names of the previous team bundle in `folder`, which `mate export --force` may
    replace; an `ExportError` saying why when `folder` is anything else.

    A previous bundle is a folder holding a bundle manifest (`manifest.json` of this format,
    any readable version) and nothing but bundle files: the manifest, `SHA256SUMS` and the model
    files the manifest lists, each a regular file (not a link). A folder holding a run lock
    (`mate.files.LOCK_NAME`: a run or grid folder, perhaps being written right now), a sub-folder
    or any other file is refused: replacing it would lose what is not the bundle's. An empty
    folder gives an empty list. The hashes are not checked: a damaged bundle may be replaced.
    """
    folder = Path(folder)
    try:
        entries = {e.name: e for e in os.scandir(folder)}
    except OSError as err:
        raise ExportError(f"cannot list {folder}: {err.strerror or err}") from None
    if not entries:
        return []
    advice = "--force replaces only a previous bundle written by `mate export`; export into another folder, or empty this one yourself"
    if LOCK_NAME in entries:
        raise ExportError(f"{folder} holds a run lock ({LOCK_NAME}): it is a run or grid folder, not a team bundle; {advice}")
    man_path = folder / MANIFEST_NAME
    if MANIFEST_NAME not in entries:
        raise ExportError(f"{folder} is not a team bundle (no {MANIFEST_NAME}); {advice}")
    try:
        if not entries[MANIFEST_NAME].is_file(follow_symlinks=False):
            raise ExportError(f"{man_path} is not a regular file, so {folder} is not a team bundle; {advice}")
        manifest = json.loads(man_path.read_bytes())
    except OSError as err:
        raise ExportError(f"cannot read {man_path}: {err.strerror or err}") from None
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ExportError(f"{man_path} is not valid JSON, so {folder} is not a team bundle; {advice}") from None
    models = manifest.get("models") if isinstance(manifest, dict) else None
    model_files = [m.get("file") for m in models if isinstance(m, dict)] if isinstance(models, list) else None
    if (
        not isinstance(manifest, dict)
        or manifest.get("format") != FORMAT_NAME
        or manifest.get("format_version") not in READABLE_FORMATS
        or model_files is None
        or not all(_plain_file_name(f) for f in model_files)
    ):
        raise ExportError(f"{man_path} is not a team bundle's manifest (format {FORMAT_NAME!r}, a list of models); {advice}")
    allowed = {MANIFEST_NAME, CHECKSUMS_NAME, *model_files}
    others = sorted(name for name in entries if name not in allowed)
    if others:
        shown = ", ".join(others[:5]) + (f" and {len(others) - 5} more" if len(others) > 5 else "")
        raise ExportError(f"{folder} is not only a team bundle: it also holds {shown}; {advice}")
    for name, entry in sorted(entries.items()):
        try:
            regular = stat.S_ISREG(entry.stat(follow_symlinks=False).st_mode)
        except OSError as err:
            raise ExportError(f"cannot inspect {folder / name}: {err.strerror or err}") from None
        if not regular:
            raise ExportError(f"{folder / name} is not a regular file, so {folder} is not only a team bundle; {advice}")
    return sorted(entries)
