"""The bundle contract has one machine-readable home, `models/contract.json`: the compiled module
serves exactly that file, the prose table of `models/README.md` says the same, and the exporter's
manifests follow it. Needs neither torch nor onnx."""

from __future__ import annotations

import json
import re
from pathlib import Path

from mate import _core
from mate.export import bundle

REPO = Path(__file__).resolve().parents[3]
ROLES = {"policy": "policy", "encoder": "encoder", "joint encoder": "joint_encoder", "mixer": "mixer"}


def _readme_table() -> dict[str, tuple[list[tuple[str, list[str]]], list[tuple[str, list[str]]]]]:
    text = (REPO / "models" / "README.md").read_text()
    section = text.split("## Tensors", 1)[1].split("\n## ", 1)[0]
    out = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0] in ROLES:

            def tensors(cell: str) -> list[tuple[str, list[str]]]:
                return [(name, [d.strip() for d in dims.split(",")]) for name, dims in re.findall(r"`(\w+) \[([^\]]*)\]`", cell)]

            out[ROLES[cells[0]]] = (tensors(cells[1]), tensors(cells[2]))
    return out


def test_the_compiled_contract_is_the_file() -> None:
    assert _core.bundle_contract() == (REPO / "models" / "contract.json").read_text()


def test_readme_table_matches_the_contract() -> None:
    table = _readme_table()
    contract = json.loads((REPO / "models" / "contract.json").read_text())
    assert set(table) == set(contract["tensors"]) == set(ROLES.values())
    for role, spec in contract["tensors"].items():
        for side, listed in zip(("inputs", "outputs"), table[role], strict=True):
            want = [(t["name"], [str(d) for d in t["shape"]]) for t in spec[side]]
            assert listed == want, (role, side)


def test_role_tensors_resolve_sizes_and_drop_the_absent_embedding() -> None:
    sizes = {"n_agents": 3, "obs_dim": 14, "n_actions": 5, "actor_hidden": 8, "encoder_hidden": 4, "latent_dim": 2, "embedding_dim": 4}
    inputs, outputs = bundle.role_tensors("policy", sizes)
    assert [(t["name"], t["shape"]) for t in inputs] == [
        ("obs", ["batch", 14]),
        ("task_embedding", ["batch", 4]),
        ("state_in", ["batch", 8]),
    ]
    assert [t["name"] for t in outputs] == ["logits", "state_out"] and {t["dtype"] for t in inputs + outputs} == {"float32"}
    inputs, _ = bundle.role_tensors("policy", {**sizes, "latent_dim": 0, "embedding_dim": 0})
    assert [t["name"] for t in inputs] == ["obs", "state_in"]
    joint, _ = bundle.role_tensors("joint_encoder", sizes)
    assert [t["shape"] for t in joint] == [["batch", 3, 14], ["batch", 3, 5], ["batch", 3], ["batch", 4]]


def test_checksum_lists_round_trip_and_are_strict(tmp_path: Path) -> None:
    import pytest

    from mate.errors import ExportError

    hashes = {"policy_1.onnx": "b" * 64, "policy_0.onnx": "a" * 64}
    text = bundle.checksums_text(hashes)
    assert text.splitlines()[0].endswith("  policy_0.onnx")
    assert bundle.parse_checksums(text, tmp_path) == hashes
    for bad in ("A" * 64 + "  x.onnx\n", "a" * 63 + "  x.onnx\n", "a" * 64 + " x.onnx\n", "a" * 64 + "  ../x.onnx\n", text + text):
        with pytest.raises(ExportError):
            bundle.parse_checksums(bad, tmp_path)
    # like the Rust reader: every line ends with a newline (it was accepted without the last one)
    with pytest.raises(ExportError, match="line 2: the last line does not end with a newline"):
        bundle.parse_checksums(text[:-1], tmp_path)


def _sealed_bundle(folder: Path) -> Path:
    """A bundle folder whose hashes load_manifest checks (the contract is not its business)."""
    folder.mkdir()
    models = {"policy_0.onnx": b"model zero", "policy_1.onnx": b"model one"}
    for name, data in models.items():
        (folder / name).write_bytes(data)
    manifest = {"format": bundle.FORMAT_NAME, "format_version": bundle.BUNDLE_FORMAT, "models": [{"file": n} for n in models]}
    (folder / bundle.MANIFEST_NAME).write_bytes(bundle.manifest_bytes(manifest))
    (folder / bundle.CHECKSUMS_NAME).write_text(bundle.checksums_text({n: bundle.sha256_bytes(d) for n, d in models.items()}))
    return folder


def test_load_manifest_reads_regular_files_of_the_folder_only(tmp_path: Path) -> None:
    """A FIFO blocked load_manifest forever, a link to /dev/zero was read until memory ran out, a
    folder or a missing model file was a traceback (IsADirectoryError, FileNotFoundError)."""
    import os

    import pytest

    from mate.errors import ExportError

    assert bundle.load_manifest(_sealed_bundle(tmp_path / "ok")).hashes.keys() == {"policy_0.onnx", "policy_1.onnx"}
    damages = {
        "fifo": (lambda p: os.mkfifo(p), "is not a regular file"),
        "folder": (lambda p: p.mkdir(), "is not a regular file"),
        "link to /dev/zero": (lambda p: p.symlink_to("/dev/zero"), "is a symbolic link"),
        "link to a copy": (lambda p: p.symlink_to(tmp_path / "ok" / p.name), "is a symbolic link"),
        "deleted": (lambda p: None, "missing"),
    }
    for name in (bundle.MANIFEST_NAME, bundle.CHECKSUMS_NAME, "policy_1.onnx"):
        for i, (damage, match) in enumerate(damages.values()):
            b = _sealed_bundle(tmp_path / f"{name}-{i}")
            (b / name).unlink()
            damage(b / name)
            with pytest.raises(ExportError, match=match if name != bundle.MANIFEST_NAME or i != 4 else "no manifest"):
                bundle.load_manifest(b)
    big = _sealed_bundle(tmp_path / "big")
    with open(big / bundle.MANIFEST_NAME, "r+b") as f:
        f.truncate(bundle.MAX_MANIFEST_BYTES + 1)
    with pytest.raises(ExportError, match="over the .*-byte limit"):
        bundle.load_manifest(big)


def test_load_manifest_refuses_manifests_whose_model_list_is_not_plain_files(tmp_path: Path) -> None:
    import pytest

    from mate.errors import ExportError

    for i, (models, match) in enumerate(
        [
            ({"file": "policy_0.onnx"}, "must be a list of models"),
            ([1], "must be a list of models"),
            ([{"file": "../policy_0.onnx"}], "directly in the bundle folder"),
            ([{"file": "/etc/passwd"}], "directly in the bundle folder"),
            ([{"file": 5}], "directly in the bundle folder"),
            ([{"file": "policy_0.onnx"}, {"file": "policy_0.onnx"}], "listed twice"),
        ]
    ):
        b = _sealed_bundle(tmp_path / str(i))
        manifest = json.loads((b / bundle.MANIFEST_NAME).read_text())
        manifest["models"] = models
        (b / bundle.MANIFEST_NAME).write_bytes(bundle.manifest_bytes(manifest))
        with pytest.raises(ExportError, match=match):
            bundle.load_manifest(b)
    b = _sealed_bundle(tmp_path / "list")
    (b / bundle.MANIFEST_NAME).write_text("[1]")
    with pytest.raises(ExportError, match="a manifest is a JSON object, this is a list"):
        bundle.read_manifest(b)


def test_one_algorithm_list_in_both_languages() -> None:
    """The registry's algorithms are the contract's, in order, and each trains the variant the
    contract names (`none` for MAA2C, else the variant of the same name)."""
    from mate.config.registry import ALGORITHMS, MATE_ALGORITHMS

    algorithms = json.loads(_core.bundle_contract())["algorithms"]
    assert tuple(algorithms) == ALGORITHMS
    assert {a: v for a, v in algorithms.items() if v != "none"} == {a: a for a in MATE_ALGORITHMS}
    assert [a for a, v in algorithms.items() if v == "none"] == ["maa2c"]
