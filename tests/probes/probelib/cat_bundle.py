"""`bundle`: a team bundle exported from a tiny trained Mix-MATE run (`mate export RUN --out B`),
then damaged, and loaded by `mate-rt inspect/eval/embed/render` on both backends and by the Python
side (`mate.export.bundle.load_manifest`, `mate analyse`).

Damages: every file truncated, emptied, bit-flipped, deleted, replaced by a folder, a FIFO, a link
to /dev/zero or a link to an identical copy outside the bundle; manifest fields edited without
and with recomputed hashes (the new manifest hash written into every model's metadata and
SHA256SUMS rewritten, so only the contract checks can refuse); SHA256SUMS malformed; models edited
(then re-hashed): NaN / +-inf weights, external-data initializers, opsets out of range, renamed or
reshaped tensors, an unsupported operator, a huge declared initializer, swapped models. Also
`mate-rt embed/render --out` pointing into the bundle or at a link to a bundle file: the bundle
must survive. Expected: a clean refusal ('any' for harmless edits); afterwards the bundle folder
must be as it was (the tools only read it) and nothing new may appear outside the case folder.
For `load_manifest`, which checks hashes only (its docstring), a contract edit with recomputed
hashes may be accepted.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from probelib import core
from probelib.core import MATE, MATE_RT, PY, Case, Result, Watch, Work

MODEL_FILES = ["policy_0.onnx", "policy_1.onnx", "encoder_0.onnx", "encoder_1.onnx", "mixer.onnx"]
FILES = ["manifest.json", "SHA256SUMS", *MODEL_FILES]

Damage = Callable[[Path, Path], None]  # (bundle, case folder)


# ---------------------------------------------------------------------------------------------
# helpers


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _rehash(b: Path) -> None:
    """Make the bundle consistent again after an edit: every model's mate.manifest_sha256 = the
    manifest file's hash, SHA256SUMS = the models' hashes (the files the manifest lists)."""
    import onnx

    mhash = _sha((b / "manifest.json").read_bytes())
    try:
        listed = [m["file"] for m in json.loads((b / "manifest.json").read_bytes())["models"]]
    except (ValueError, KeyError, TypeError):
        listed = MODEL_FILES
    for name in MODEL_FILES:
        p = b / name
        if not p.is_file() or p.is_symlink():
            continue
        m = onnx.load(str(p), load_external_data=False)
        for prop in m.metadata_props:
            if prop.key == "mate.manifest_sha256":
                prop.value = mhash
        p.write_bytes(m.SerializeToString())
    lines = []
    for name in sorted(n for n in listed if isinstance(n, str)):
        p = b / name
        if p.is_file():
            lines.append(f"{_sha(p.read_bytes())}  {name}\n")
    (b / "SHA256SUMS").write_text("".join(lines))


def _manifest_edit(fn: Callable[[dict], Any], rehash: bool) -> Damage:
    def damage(b: Path, d: Path) -> None:  # noqa: ARG001
        man = json.loads((b / "manifest.json").read_bytes())
        fn(man)
        (b / "manifest.json").write_text(json.dumps(man, indent=2) + "\n")
        if rehash:
            _rehash(b)

    return damage


def _manifest_bytes(data: bytes, rehash: bool) -> Damage:
    def damage(b: Path, d: Path) -> None:  # noqa: ARG001
        (b / "manifest.json").write_bytes(data)
        if rehash:
            _rehash(b)

    return damage


def _model_edit(name: str, fn: Callable[[Any, Path], None], meta: bool = True) -> Damage:
    def damage(b: Path, d: Path) -> None:
        import onnx

        m = onnx.load(str(b / name))
        fn(m, d)
        (b / name).write_bytes(m.SerializeToString())
        if meta:
            _rehash(b)
        else:  # SHA256SUMS only: the edited metadata stays
            lines = [f"{_sha((b / n).read_bytes())}  {n}\n" for n in sorted(MODEL_FILES)]
            (b / "SHA256SUMS").write_text("".join(lines))

    return damage


def _set(path: list[Any], value: Any) -> Callable[[dict], None]:
    def fn(man: dict) -> None:
        obj: Any = man
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value

    return fn


def _del(path: list[Any]) -> Callable[[dict], None]:
    def fn(man: dict) -> None:
        obj: Any = man
        for k in path[:-1]:
            obj = obj[k]
        del obj[path[-1]]

    return fn


# ---------------------------------------------------------------------------------------------
# the damages


def _file_damages(rng: random.Random) -> list[tuple[str, Damage, str]]:
    out: list[tuple[str, Damage, str]] = []
    for name in FILES:

        def trunc(b: Path, d: Path, name: str = name) -> None:  # noqa: ARG001
            data = (b / name).read_bytes()
            (b / name).write_bytes(data[: len(data) // 2])

        def empty(b: Path, d: Path, name: str = name) -> None:  # noqa: ARG001
            (b / name).write_bytes(b"")

        def flip(b: Path, d: Path, name: str = name, frac: float = rng.random()) -> None:  # noqa: ARG001
            data = bytearray((b / name).read_bytes())
            data[int(len(data) * frac) % len(data)] ^= 0x01
            (b / name).write_bytes(bytes(data))

        def delete(b: Path, d: Path, name: str = name) -> None:  # noqa: ARG001
            (b / name).unlink()

        def folder(b: Path, d: Path, name: str = name) -> None:  # noqa: ARG001
            (b / name).unlink()
            (b / name).mkdir()

        def fifo(b: Path, d: Path, name: str = name) -> None:  # noqa: ARG001
            (b / name).unlink()
            os.mkfifo(b / name)

        def devzero(b: Path, d: Path, name: str = name) -> None:  # noqa: ARG001
            (b / name).unlink()
            os.symlink("/dev/zero", b / name)

        def outside(b: Path, d: Path, name: str = name) -> None:
            (d / "elsewhere").mkdir(exist_ok=True)
            shutil.move(str(b / name), d / "elsewhere" / name)
            os.symlink(d / "elsewhere" / name, b / name)

        out += [
            (f"{name}:truncated", trunc, "error"),
            (f"{name}:empty", empty, "error"),
            (f"{name}:bitflip", flip, "error"),
            (f"{name}:deleted", delete, "error"),
            (f"{name}:folder", folder, "error"),
            (f"{name}:fifo", fifo, "error"),
            (f"{name}:link-dev-zero", devzero, "error"),
            (f"{name}:link-outside-identical", outside, "any"),
        ]
    return out


MANIFEST_EDITS: list[tuple[str, Callable[[dict], Any], str]] = [
    ("format=x", _set(["format"], "x"), "error"),
    ("format_version=3", _set(["format_version"], 3), "error"),
    ("format_version=1", _set(["format_version"], 1), "error"),
    ("format_version='2'", _set(["format_version"], "2"), "error"),
    ("format_version=null", _set(["format_version"], None), "error"),
    ("task=mpe-navigation-pen1", _set(["task"], "mpe-navigation-pen1"), "error"),
    ("task=lbf-8x8-4p-4f", _set(["task"], "lbf-8x8-4p-4f"), "error"),
    ("task=nope", _set(["task"], "nope"), "error"),
    ("task=lbf-10x10-2p-2f-coop", _set(["task"], "lbf-10x10-2p-2f-coop"), "any"),
    ("algorithm=maa2c", _set(["algorithm"], "maa2c"), "error"),
    ("algorithm=cen-mate", _set(["algorithm"], "cen-mate"), "error"),
    ("variant=ind-mate", _set(["variant"], "ind-mate"), "error"),
    ("decentralised=false", _set(["decentralised"], False), "error"),
    ("n_agents=3", _set(["n_agents"], 3), "error"),
    ("n_agents=0", _set(["n_agents"], 0), "error"),
    ("n_agents=-1", _set(["n_agents"], -1), "error"),
    ("n_agents=2**64", _set(["n_agents"], 2**64), "error"),
    ("n_agents=2.0", _set(["n_agents"], 2.0), "error"),
    ("obs_dim=74", _set(["obs_dim"], 74), "error"),
    ("obs_dim=2**31", _set(["obs_dim"], 2**31), "error"),
    ("n_actions=5", _set(["n_actions"], 5), "error"),
    ("actor_hidden=64", _set(["actor_hidden"], 64), "error"),
    ("embedding_dim=5", _set(["embedding_dim"], 5), "error"),
    ("latent_dim=2**20+1", _set(["latent_dim"], 2**20 + 1), "error"),
    ("opset=6", _set(["opset"], 6), "error"),
    ("opset=22", _set(["opset"], 22), "error"),
    ("opset='17'", _set(["opset"], "17"), "error"),
    ("opset=16", _set(["opset"], 16), "error"),
    ("runtime.encoder_state=bogus", _set(["runtime", "encoder_state"], "bogus"), "error"),
    ("runtime.embedding_after_done=bogus", _set(["runtime", "embedding_after_done"], "bogus"), "error"),
    ("runtime.encoder_state=reset_every_step", _set(["runtime", "encoder_state"], "reset_every_step"), "any"),
    ("runtime=missing", _del(["runtime"]), "error"),
    ("models=[]", _set(["models"], []), "error"),
    ("models=dict", _set(["models"], {}), "error"),
    ("models=[1]", _set(["models"], [1]), "error"),
    ("models drop policy_1", lambda m: m["models"].pop(1), "error"),
    ("models duplicate policy_0", lambda m: m["models"].insert(1, dict(m["models"][0])), "error"),
    ("models[0].file=../x", _set(["models", 0, "file"], "../policy_0.onnx"), "error"),
    ("models[0].file=/etc/passwd", _set(["models", 0, "file"], "/etc/passwd"), "error"),
    ("models[0].file=missing", _del(["models", 0, "file"]), "error"),
    ("models[0].file=5", _set(["models", 0, "file"], 5), "error"),
    ("models[0].role=bogus", _set(["models", 0, "role"], "bogus"), "error"),
    ("models[0].agent=5", _set(["models", 0, "agent"], 5), "error"),
    ("models[0].agent=-1", _set(["models", 0, "agent"], -1), "error"),
    ("models[0].inputs[0].name=x", _set(["models", 0, "inputs", 0, "name"], "x"), "error"),
    ("models[0].inputs[0].shape=[batch,74]", _set(["models", 0, "inputs", 0, "shape"], ["batch", 74]), "error"),
    ("models[0].inputs[0].dtype=float64", _set(["models", 0, "inputs", 0, "dtype"], "float64"), "error"),
    ("models[0].outputs=[]", _set(["models", 0, "outputs"], []), "error"),
    ("models[0].sha256 added", _set(["models", 0, "sha256"], "0" * 64), "error"),
    ("extra top-level key", _set(["surprise"], {"a": 1}), "any"),
    ("provenance removed", _del(["provenance"]), "any"),
    ("manifest is {}", lambda m: m.clear(), "error"),
]
RAW_MANIFESTS: list[tuple[str, bytes, str]] = [
    ("not JSON", b"{not json", "error"),
    ("JSON list", b"[1, 2, 3]\n", "error"),
    ("JSON string", b'"mate-team-bundle"\n', "error"),
    ("non-UTF-8", b'{"format": "\xff\xfe"}\n', "error"),
    ("NaN literal", b'{"format": "mate-team-bundle", "format_version": 2, "n_agents": NaN}\n', "error"),
    ("deeply nested", b"[" * 100000 + b"]" * 100000, "error"),
    ("17 MB", b'{"format": "mate-team-bundle", "pad": "' + b"x" * (17 << 20) + b'"}\n', "error"),
    ("BOM", b"\xef\xbb\xbf{}", "error"),
]


def _checksum_edits() -> list[tuple[str, Callable[[str], str], str]]:
    return [
        ("extra line", lambda t: t + "0" * 64 + "  extra.onnx\n", "error"),
        ("missing line", lambda t: "".join(t.splitlines(True)[1:]), "error"),
        ("upper-case hex", lambda t: t.upper().replace(".ONNX", ".onnx"), "error"),
        ("one space", lambda t: t.replace("  ", " "), "error"),
        ("CRLF", lambda t: t.replace("\n", "\r\n"), "error"),
        ("no final newline", lambda t: t.rstrip("\n"), "error"),
        ("duplicate line", lambda t: t + t.splitlines(True)[0], "error"),
        ("out of order", lambda t: "".join(reversed(t.splitlines(True))), "error"),
        ("binary marker", lambda t: t.replace("  ", " *"), "error"),
        ("path traversal", lambda t: t.replace("  policy_0.onnx", "  ../policy_0.onnx"), "error"),
        ("blank line", lambda t: t + "\n", "error"),
        ("wrong hash", lambda t: ("0" * 64) + t[64:], "error"),
    ]


def _initializer(m: Any, how: str) -> None:
    import numpy as np
    from onnx import numpy_helper

    init = next(i for i in m.graph.initializer if len(i.dims) == 2)
    arr = numpy_helper.to_array(init).copy()
    if how == "nan":
        arr.flat[0] = np.nan
    elif how == "inf":
        arr.flat[0] = np.inf
    elif how == "-inf":
        arr[:] = -np.inf
    new = numpy_helper.from_array(arr.astype(np.float32), init.name)
    init.CopyFrom(new)


def _external(m: Any, d: Path, location: str) -> None:
    from onnx import TensorProto

    init = next(i for i in m.graph.initializer if len(i.dims) == 2)
    init.ClearField("raw_data")
    init.ClearField("float_data")
    init.data_location = TensorProto.EXTERNAL
    del init.external_data[:]
    for k, v in (("location", location), ("offset", "0"), ("length", str(4 * init.dims[0] * init.dims[1]))):
        e = init.external_data.add()
        e.key, e.value = k, v
    if not location.startswith("/") and ".." not in location:
        (d / "ext-target").write_bytes(b"\0" * (4 * init.dims[0] * init.dims[1]))


def _opset(m: Any, version: int) -> None:
    m.opset_import[0].version = version


def _rename_input(m: Any) -> None:
    old = m.graph.input[0].name
    m.graph.input[0].name = "observation"
    for n in m.graph.node:
        for i, x in enumerate(n.input):
            if x == old:
                n.input[i] = "observation"


def _reshape_input(m: Any) -> None:
    m.graph.input[0].type.tensor_type.shape.dim[1].dim_value = 74


def _dtype_output(m: Any) -> None:
    m.graph.output[0].type.tensor_type.elem_type = 11  # DOUBLE


def _unsupported_op(m: Any) -> None:
    n = m.graph.node[-1]
    out = n.output[0]
    n.output[0] = out + "_pre"
    from onnx import helper

    m.graph.node.append(helper.make_node("Erf", [out + "_pre"], [out]))


def _huge_initializer(m: Any) -> None:
    from onnx import TensorProto

    t = TensorProto()
    t.name = "huge_declared"
    t.data_type = TensorProto.FLOAT
    t.dims.extend([1 << 20, 1 << 20])
    m.graph.initializer.append(t)


def _cycle(m: Any) -> None:
    a, b = m.graph.node[1], m.graph.node[2]
    a.input[0] = b.output[0]


def _duplicate_output(m: Any) -> None:
    m.graph.node[2].output[0] = m.graph.node[1].output[0]


def _meta(key: str, value: str) -> Callable[[Any, Path], None]:
    def fn(m: Any, d: Path) -> None:  # noqa: ARG001
        for p in m.metadata_props:
            if p.key == key:
                p.value = value

    return fn


def _swap_models(a: str, b: str) -> Damage:
    def damage(bundle: Path, d: Path) -> None:
        tmp = d / "swap.tmp"
        shutil.move(str(bundle / a), tmp)
        shutil.move(str(bundle / b), bundle / a)
        shutil.move(str(tmp), bundle / b)
        _rehash(bundle)

    return damage


def _model_damages() -> list[tuple[str, Damage, str]]:
    out: list[tuple[str, Damage, str]] = []
    for name in ("policy_0.onnx", "encoder_1.onnx"):
        out += [
            (f"{name}:NaN weight (rehashed)", _model_edit(name, lambda m, d: _initializer(m, "nan")), "error"),
            (f"{name}:+inf weight (rehashed)", _model_edit(name, lambda m, d: _initializer(m, "inf")), "error"),
            (f"{name}:-inf weights (rehashed)", _model_edit(name, lambda m, d: _initializer(m, "-inf")), "error"),
            (f"{name}:external data in bundle (rehashed)", _model_edit(name, lambda m, d: _external(m, d, "ext-target")), "error"),
            (
                f"{name}:external data ../../etc/passwd (rehashed)",
                _model_edit(name, lambda m, d: _external(m, d, "../../../../etc/passwd")),
                "error",
            ),
            (f"{name}:external data /dev/zero (rehashed)", _model_edit(name, lambda m, d: _external(m, d, "/dev/zero")), "error"),
            (f"{name}:opset 6 (rehashed)", _model_edit(name, lambda m, d: _opset(m, 6)), "error"),
            (f"{name}:opset 22 (rehashed)", _model_edit(name, lambda m, d: _opset(m, 22)), "error"),
            (f"{name}:opset 16 != manifest (rehashed)", _model_edit(name, lambda m, d: _opset(m, 16)), "error"),
            (f"{name}:input renamed (rehashed)", _model_edit(name, lambda m, d: _rename_input(m)), "error"),
            (f"{name}:input reshaped (rehashed)", _model_edit(name, lambda m, d: _reshape_input(m)), "error"),
            (f"{name}:output float64 (rehashed)", _model_edit(name, lambda m, d: _dtype_output(m)), "error"),
            (f"{name}:unsupported op Erf (rehashed)", _model_edit(name, lambda m, d: _unsupported_op(m)), "any"),
            (f"{name}:huge declared initializer (rehashed)", _model_edit(name, lambda m, d: _huge_initializer(m)), "error"),
            (f"{name}:graph cycle (rehashed)", _model_edit(name, lambda m, d: _cycle(m)), "error"),
            (f"{name}:duplicate output name (rehashed)", _model_edit(name, lambda m, d: _duplicate_output(m)), "error"),
            (f"{name}:mate.task edited (rehashed)", _model_edit(name, _meta("mate.task", "mpe-navigation-pen1")), "error"),
            (
                f"{name}:mate.agent edited (rehashed)",
                _model_edit(name, _meta("mate.agent", "1" if name.endswith("0.onnx") else "0")),
                "error",
            ),
            (f"{name}:mate.role edited (rehashed)", _model_edit(name, _meta("mate.role", "mixer")), "error"),
            (
                f"{name}:manifest hash zeroed (rehashed SUMS)",
                _model_edit(name, _meta("mate.manifest_sha256", "0" * 64), meta=False),
                "error",
            ),
        ]
    out.append(("swap policy_0<->policy_1 (rehashed)", _swap_models("policy_0.onnx", "policy_1.onnx"), "error"))
    out.append(("swap encoder_0<->encoder_1 (rehashed)", _swap_models("encoder_0.onnx", "encoder_1.onnx"), "error"))
    out.append(("swap policy_0<->encoder_0 (rehashed)", _swap_models("policy_0.onnx", "encoder_0.onnx"), "error"))
    return out


def _damages(rng: random.Random) -> list[tuple[str, Damage, str]]:
    out = _file_damages(rng)
    raw = set(rng.sample(range(len(MANIFEST_EDITS)), 12))
    for i, (name, fn, exp) in enumerate(MANIFEST_EDITS):
        if i in raw:  # an edit without new hashes: any reader that checks the manifest hash refuses it
            out.append((f"manifest:{name}", _manifest_edit(fn, False), "error"))
        out.append((f"manifest:{name} (rehashed)", _manifest_edit(fn, True), exp))
    for name, data, exp in RAW_MANIFESTS:
        out.append((f"manifest:{name}", _manifest_bytes(data, False), exp))
    for name, fn, exp in _checksum_edits():

        def damage(b: Path, d: Path, fn: Callable[[str], str] = fn) -> None:  # noqa: ARG001
            (b / "SHA256SUMS").write_text(fn((b / "SHA256SUMS").read_text()))

        out.append((f"SHA256SUMS:{name}", damage, exp))
    out += _model_damages()
    return out


# ---------------------------------------------------------------------------------------------
# consumers

PY_LOAD = (
    "import sys\nfrom mate.errors import MateError\nfrom mate.export.bundle import load_manifest\n"
    "try:\n    load_manifest(sys.argv[1])\nexcept MateError as e:\n    print('mate: error:', e, file=sys.stderr); sys.exit(2)\n"
)

CONSUMERS: dict[str, Callable[[Path, Path], list[str]]] = {
    "inspect": lambda b, d: [MATE_RT, "inspect", str(b)],
    "inspect-no-load": lambda b, d: [MATE_RT, "inspect", str(b), "--no-load"],
    "eval-native": lambda b, d: [MATE_RT, "eval", str(b), "--episodes", "2", "--backend", "native"],
    "eval-ort": lambda b, d: [MATE_RT, "eval", str(b), "--episodes", "2", "--backend", "ort"],
    "embed-native": lambda b, d: [MATE_RT, "embed", str(b), "--episodes", "2", "--backend", "native", "--out", str(d / "e.csv")],
    "embed-ort": lambda b, d: [MATE_RT, "embed", str(b), "--episodes", "2", "--backend", "ort", "--out", str(d / "e.parquet")],
    "render-native": lambda b, d: [MATE_RT, "render", "--bundle", str(b), "--steps", "3", "--backend", "native", "--out", str(d / "r.gif")],
    "render-ort": lambda b, d: [MATE_RT, "render", "--bundle", str(b), "--steps", "3", "--backend", "ort", "--out", str(d / "r.gif")],
    "bench-native": lambda b, d: [MATE_RT, "bench", str(b), "--steps", "5", "--batch", "2", "--backend", "native"],
    "py-load_manifest": lambda b, d: [PY, "-c", PY_LOAD, str(b)],
    "mate-analyse": lambda b, d: [MATE, "analyse", str(b), "--out", str(d / "an"), "--episodes", "2", "--max-points", "100"],
}
SOMETIMES = ["inspect-no-load", "embed-native", "embed-ort", "render-native", "render-ort", "bench-native"]


# manifest edits that load_manifest must refuse: they break the list of files it hashes. Dropping
# a model (with SHA256SUMS rewritten to match) leaves a consistent list: a contract matter
# (a policy per agent), which mate-runtime checks and load_manifest does not (its docstring).
STRUCTURAL = ("models=[1]", "models=dict", "models[0].file", "format_version", "manifest is {}", "models duplicate")
# consumers that load the models under ONNX Runtime (inspect: ORT is its fatal check, the native
# backend's verdict is a note)
ORT_LOADERS = ("inspect", "eval-ort", "embed-ort", "render-ort")


def _expected(consumer: str, damage: str, exp: str) -> str:
    if consumer == "py-load_manifest":
        # it checks the model files' hashes only (its docstring): a manifest field edit may pass,
        # but a manifest it cannot read or a model file it cannot hash must be a clean error
        if damage.startswith("manifest:") and not any(k in damage for k in STRUCTURAL) and not any(k[0] in damage for k in RAW_MANIFESTS):
            return "any"
        if "(rehashed" in damage and not damage.startswith("manifest:"):
            return "any"
        if damage.endswith(":link-outside-identical"):
            return "any"
        if damage.startswith("SHA256SUMS:") and damage.split(":")[1] in ("out of order",):
            return "any"
    if "huge declared initializer" in damage and consumer in ORT_LOADERS:
        # an initializer no node reads that declares 2^40 floats and holds none: ONNX Runtime
        # drops it unread (the RSS check above still catches an allocation), the native backend
        # refuses it; the model's outputs are those of the sound model either way
        return "any"
    if consumer == "inspect-no-load" and damage.startswith("manifest:") and ("(rehashed" not in damage or "task=" in damage):
        return "any"  # the manifest hash and the task's sizes are checked when the models load
    if consumer == "inspect-no-load" and any(
        k in damage
        for k in (
            "weight",
            "opset",
            "input",
            "output",
            "op Erf",
            "initializer",
            "cycle",
            "duplicate output",
            "external",
            "mate.",
            "manifest hash",
        )
    ):
        return "any"
    if consumer in (
        "render-native",
        "render-ort",
        "eval-native",
        "eval-ort",
        "embed-native",
        "embed-ort",
        "bench-native",
    ) and damage.startswith("mixer.onnx"):
        return "any" if "manifest" not in damage else exp  # acting does not use the mixer
    return exp


def _runner(work: Work, damage: Damage, consumer: str, expected: str) -> Callable[[Case], Result]:
    def go(case: Case) -> Result:
        d = work.case_dir(case.id)
        try:
            b = core.copy_tree(core.mix_bundle(work), d / "bundle")
            damage(b, d)
            watch = Watch(
                protected=[b, *([d / "elsewhere"] if (d / "elsewhere").exists() else [])],
                outside=[Path("/etc")] if "etc" in case.id else [],
            )
            argv = CONSUMERS[consumer](b, d)
            timeout = 150 if consumer == "mate-analyse" else 30
            p = core.run(argv, cwd=d, timeout=timeout)
            res = core.classify(p, expected)
            if p.maxrss_kb > (2 << 20):
                return Result("wrong", f"peak RSS {p.maxrss_kb // 1024} MB; {res.detail[:200]}")
            res = core.with_watch(res, watch)
            watch.remove_new()
            return res
        finally:
            work.done(d)

    return go


def _out_cases(work: Work) -> list[Case]:
    """`--out` into the bundle or through a link to one of its files: the bundle must survive."""
    outs = {
        "manifest.json": lambda b, d: b / "manifest.json",
        "policy_0.onnx": lambda b, d: b / "policy_0.onnx",
        "SHA256SUMS": lambda b, d: b / "SHA256SUMS",
        "the bundle folder": lambda b, d: b,
        "link to manifest": lambda b, d: (os.symlink(b / "manifest.json", d / "link.csv"), d / "link.csv")[1],
        "link to policy_0": lambda b, d: (os.symlink(b / "policy_0.onnx", d / "link.parquet"), d / "link.parquet")[1],
        "dangling link": lambda b, d: (os.symlink(d / "nothing", d / "dangle.csv"), d / "dangle.csv")[1],
        "new file in bundle": lambda b, d: b / "embeddings.csv",
    }
    cases = []
    for name, make in outs.items():
        for tool in ("embed-native", "embed-ort", "render-native"):

            def go(case: Case, make: Callable = make, tool: str = tool, name: str = name) -> Result:
                d = work.case_dir(case.id)
                try:
                    b = core.copy_tree(core.mix_bundle(work), d / "bundle")
                    out = make(b, d)
                    watch = Watch(protected=[b])
                    if tool.startswith("embed"):
                        argv = [MATE_RT, "embed", str(b), "--episodes", "2", "--backend", tool.split("-")[1], "--out", str(out)]
                    else:
                        argv = [MATE_RT, "render", "--bundle", str(b), "--steps", "3", "--backend", "native", "--out", str(out)]
                    p = core.run(argv, cwd=d, timeout=30)
                    exp = "any" if name in ("dangling link", "new file in bundle") else "error"
                    res = core.classify(p, exp)
                    if name == "new file in bundle":
                        watch = Watch(protected=[b])  # only the new file may differ: checked by name below
                    loss = core.lost_or_changed(watch.protected[b], core.tree_state(b))
                    if loss:
                        return Result("wrong", f"the bundle changed: {loss}; {res.detail[:200]}")
                    if name == "link to manifest" and (d / "link.csv").is_symlink() and res.outcome == "accepted":
                        pass
                    return res
                finally:
                    work.done(d)

            argv_shown = (
                f"mate-rt {'embed B' if tool.startswith('embed') else 'render --bundle B'} --backend {tool.split('-')[1]} --out <{name}>"
            )
            cases.append(Case(f"out:{tool}:{name}", "bundle", argv_shown, "error (bundle unchanged)", go, 0.5))
    return cases


def cases(work: Work, rng: random.Random) -> list[Case]:
    out = []
    for name, damage, exp in _damages(rng):
        # inspect loads with both backends; one eval, alternating the backend; one other reader
        consumers = ["inspect", rng.choice(["eval-native", "eval-ort"])]
        if rng.random() < 0.5:
            consumers.append(rng.choice(SOMETIMES))
        if not name.startswith(("policy", "encoder", "mixer", "swap")) or "(rehashed" not in name:
            consumers.append("py-load_manifest")
        if name in (
            "manifest.json:fifo",
            "manifest:JSON list",
            "manifest:models=[1]",
            "policy_0.onnx:fifo",
            "manifest:models[0].file=../x",
        ):
            consumers.append("mate-analyse")
        for consumer in consumers:
            e = _expected(consumer, name, exp)
            cmd = core.shell_quote(CONSUMERS[consumer](Path("B"), Path("CASE")))
            out.append(
                Case(
                    f"{consumer}:{name}",
                    "bundle",
                    f"{cmd[:300]}  # {name}",
                    e,
                    _runner(work, damage, consumer, e),
                    0.5 if consumer != "mate-analyse" else 10,
                )
            )
    return out + _out_cases(work)
