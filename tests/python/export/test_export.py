"""ONNX export: round trip, manifest contents, single files with a dynamic batch, and parity of
onnxruntime with torch over 1000-step rollouts that carry every recurrent state."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")
torch = pytest.importorskip("torch")

from parity import OnnxTeam, TorchTeam, parity_rollout  # noqa: E402

from mate.algo.networks import RecurrentActors  # noqa: E402
from mate.config.train import make_config  # noqa: E402
from mate.errors import ExportError  # noqa: E402
from mate.export.bundle import (  # noqa: E402
    BUNDLE_FORMAT,
    CHECKSUMS_NAME,
    EXPORT_OPSETS,
    MANIFEST_NAME,
    METADATA_KEYS,
    load_manifest,
    parse_checksums,
    sha256_bytes,
    sha256_file,
)
from mate.export.onnx import agent_slice, export_run, load_team  # noqa: E402
from mate.training.loop import train  # noqa: E402

torch.set_num_threads(1)
TOL = 1e-5
CASES = [
    ("maa2c", "paper"),
    ("ind-mate", "paper"),
    ("ind-mate", "reference"),
    ("cen-mate", "paper"),
    ("cen-mate", "reference"),
    ("mix-mate", "paper"),
    ("mix-mate", "reference"),
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One short training run on the fake env per (algorithm, profile), exported."""
    root = tmp_path_factory.mktemp("export")
    out = {}
    for algorithm, profile in CASES:
        run = root / f"{algorithm}-{profile}"
        cfg = make_config("fake-grid-2ag", algorithm, profile=profile, total_steps=300, seed=2, eval_episodes=2, tensorboard=False)
        train(cfg, run, env_module=fake_env.FakeEnvs)
        out[(algorithm, profile)] = (run, export_run(run, root / f"bundle-{algorithm}-{profile}"))
    return out


@pytest.mark.parametrize("algorithm,profile", CASES)
def test_parity_over_1000_steps_with_recurrent_state(runs, algorithm, profile):
    run, bundle = runs[(algorithm, profile)]
    agent, mate, cfg, _ = load_team(run)
    env = fake_env.FakeEnvs.VecEnv("fake-grid-2ag", 4, seed=11)
    worst = parity_rollout(TorchTeam(agent, mate, cfg, 4), OnnxTeam(bundle, 4), env, 1000, seed=11)
    assert worst["logits"] <= TOL and worst["embedding"] <= TOL and worst["mixing_weights"] <= TOL, worst
    assert worst["same_actions"] == 1.0


def test_parity_on_a_real_task(tmp_path):
    """An untrained Mix-MATE team on MPE (episodes of 25 steps: 40 episode ends per env)."""
    envs = pytest.importorskip("mate.envs")
    from mate.export.onnx import export_team
    from mate.training.loop import build_models

    torch.manual_seed(0)
    cfg = make_config("mpe-navigation-pen1", "mix-mate")
    info = envs.task_info("mpe-navigation-pen1")
    agent, mate = build_models(cfg, info.n_agents, info.obs_dim, info.n_actions)
    bundle = export_team(agent.eval(), mate.eval(), cfg, tmp_path / "b", provenance={"run": None, "step": 0})
    worst = parity_rollout(TorchTeam(agent, mate, cfg, 3), OnnxTeam(bundle, 3), envs.VecEnv("mpe-navigation-pen1", 3, seed=1), 1000, seed=1)
    assert worst["logits"] <= TOL and worst["embedding"] <= TOL and worst["mixing_weights"] <= TOL, worst


def test_manifest_contents(runs):
    run, bundle = runs[("mix-mate", "paper")]
    man = json.loads((bundle.path / MANIFEST_NAME).read_text())
    assert man["format"] == "mate-team-bundle" and man["format_version"] == BUNDLE_FORMAT == 2
    assert (man["task"], man["variant"], man["algorithm"]) == ("fake-grid-2ag", "mix-mate", "mix-mate")
    assert (man["n_agents"], man["obs_dim"], man["n_actions"]) == (2, 6, 5)
    assert (man["actor_hidden"], man["encoder_hidden"], man["latent_dim"], man["embedding_dim"]) == (128, 64, 3, 6)
    assert man["decentralised"] is True and man["opset"] == 17
    assert man["runtime"] == {"encoder_state": "carried", "embedding_after_done": "prior"}
    roles = sorted((m["role"], m.get("agent")) for m in man["models"])
    assert roles == sorted([("policy", 0), ("policy", 1), ("encoder", 0), ("encoder", 1), ("mixer", None)])
    sums = parse_checksums((bundle.path / CHECKSUMS_NAME).read_text(), bundle.path / CHECKSUMS_NAME)
    assert sorted(sums) == sorted(m["file"] for m in man["models"])
    for m in man["models"]:
        assert "sha256" not in m and sha256_file(bundle.path / m["file"]) == sums[m["file"]]
    policy = next(m for m in man["models"] if m["role"] == "policy")
    assert [i["name"] for i in policy["inputs"]] == ["obs", "task_embedding", "state_in"]
    assert policy["inputs"][1]["shape"] == ["batch", 6]
    assert [o["name"] for o in policy["outputs"]] == ["logits", "state_out"]
    prov = man["provenance"]
    assert prov["run"] == str(run) and prov["step"] == 300 and prov["profile"] == "paper"
    assert prov["config"]["algorithm"] == "mix-mate" and prov["checkpoint_sha256"] == sha256_file(run / "checkpoint.pt")
    cen = runs[("cen-mate", "reference")][1].manifest
    assert cen["decentralised"] is False and [m["role"] for m in cen["models"]].count("joint_encoder") == 1
    assert cen["runtime"] == {"encoder_state": "carried", "embedding_after_done": "kept"}
    assert runs[("ind-mate", "reference")][1].manifest["runtime"]["encoder_state"] == "reset_every_step"
    assert runs[("maa2c", "paper")][1].manifest["embedding_dim"] == 0


@pytest.mark.parametrize("algorithm,profile", [("cen-mate", "paper"), ("mix-mate", "paper"), ("maa2c", "paper")])
def test_single_checked_files_with_dynamic_batch(runs, algorithm, profile):
    _, bundle = runs[(algorithm, profile)]
    files = sorted(p.name for p in bundle.path.iterdir())
    assert files == sorted([MANIFEST_NAME, CHECKSUMS_NAME] + [m["file"] for m in bundle.manifest["models"]]), "no external-data sidecars"
    for m in bundle.manifest["models"]:
        model = onnx.load(str(bundle.path / m["file"]))
        onnx.checker.check_model(model, full_check=True)
        assert all(init.data_location != onnx.TensorProto.EXTERNAL for init in model.graph.initializer)
        sess = ort.InferenceSession(str(bundle.path / m["file"]), providers=["CPUExecutionProvider"])
        for batch in (1, 7):
            feeds = {i["name"]: np.zeros([batch if d == "batch" else d for d in i["shape"]], np.float32) for i in m["inputs"]}
            for out, spec in zip(sess.run(None, feeds), m["outputs"], strict=True):
                assert list(out.shape) == [batch if d == "batch" else d for d in spec["shape"]]


def test_export_cli_and_errors(runs, tmp_path, capsys):
    from mate.cli import export as export_cli

    run, _ = runs[("ind-mate", "paper")]
    parser = argparse.ArgumentParser(prog="mate")
    export_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["export", str(run), "--out", str(tmp_path / "b")])
    assert args.func(args) == 0
    assert "ind-mate team of 2 agents" in capsys.readouterr().out
    load_manifest(tmp_path / "b")
    with pytest.raises(ExportError, match="exists and is not empty"):
        export_run(run, tmp_path / "b")
    export_run(run, tmp_path / "b", overwrite=True)
    with pytest.raises(Exception, match="checkpoint not found"):
        export_run(tmp_path / "nope", tmp_path / "c")
    # a tampered file is caught by its hash
    (tmp_path / "b" / "policy_0.onnx").write_bytes(b"tampered")
    with pytest.raises(ExportError, match="policy_0.onnx: SHA-256"):
        load_manifest(tmp_path / "b")


def test_agent_slice_requires_a_leading_agent_axis():
    actors = RecurrentActors(3, 4, 2, hidden=8)
    one = agent_slice(actors, 1, 3)
    x, h = torch.randn(3, 5, 4), torch.randn(3, 5, 8)
    full_logits, full_h = actors(x, h)
    logits, h1 = one(x[1:2], h[1:2])
    assert torch.allclose(logits[0], full_logits[1]) and torch.allclose(h1[0], full_h[1])
    with pytest.raises(ExportError, match="leading agent axis of 4"):
        agent_slice(actors, 0, 4)


@pytest.mark.parametrize("algorithm,profile", [("cen-mate", "paper"), ("mix-mate", "paper"), ("maa2c", "paper")])
def test_policies_and_encoders_export_as_flat_gemm_graphs(runs, algorithm, profile):
    """Agent slices trace on 2-D tensors: one `Gemm` per layer, no agent axis added and removed,
    no 3-D `MatMul`, and no chunk bounds computed at run time (see `_AgentAxisDropped`)."""
    _, bundle = runs[(algorithm, profile)]
    for m in bundle.manifest["models"]:
        if m["role"] == "mixer":
            continue
        ops = [n.op_type for n in onnx.load(str(bundle.path / m["file"])).graph.node]
        assert ops.count("Gemm") == 5, (m["file"], ops)
        assert not {"MatMul", "Unsqueeze", "Squeeze", "Shape", "Gather", "Div"} & set(ops), (m["file"], ops)


def test_modules_that_need_the_agent_axis_export_the_3d_way(tmp_path):
    """A stacked module that does not run on 2-D tensors falls back to the traced agent axis of
    one, and still matches torch."""
    from mate.export.onnx import PolicyModel, _export_one

    class Needs3d(RecurrentActors):
        def forward(self, x, h):
            if x.dim() != 3:
                raise RuntimeError("expects (agents, batch, features)")
            return super().forward(x, h)

    torch.manual_seed(0)
    model = PolicyModel(Needs3d(2, 4, 3, hidden=8), 1, 2, with_embedding=False).eval()
    args = (torch.randn(3, 4), torch.randn(3, 8))
    model.choose_flat(args)
    assert model.flat is False
    inputs = [{"name": "obs", "shape": ["batch", 4], "dtype": "float32"}, {"name": "state_in", "shape": ["batch", 8], "dtype": "float32"}]
    outputs = [
        {"name": "logits", "shape": ["batch", 3], "dtype": "float32"},
        {"name": "state_out", "shape": ["batch", 8], "dtype": "float32"},
    ]
    _export_one(model, args, tmp_path / "p.onnx", inputs, outputs, 17)
    assert "MatMul" in [n.op_type for n in onnx.load(str(tmp_path / "p.onnx")).graph.node]
    sess = ort.InferenceSession(str(tmp_path / "p.onnx"), providers=["CPUExecutionProvider"])
    obs, h = torch.randn(5, 4), torch.randn(5, 8)
    logits, h_new = sess.run(None, {"obs": obs.numpy(), "state_in": h.numpy()})
    with torch.no_grad():
        ref_logits, ref_h = model(obs, h)
    assert np.abs(logits - ref_logits.numpy()).max() <= TOL and np.abs(h_new - ref_h.numpy()).max() <= TOL
    # the same module without the restriction takes the flat graph, with the same values
    flat = PolicyModel(RecurrentActors(2, 4, 3, hidden=8), 1, 2, with_embedding=False).eval()
    flat.choose_flat(args)
    assert flat.flat is True
    with torch.no_grad():
        a = flat(obs, h)
        flat.flat = False
        b = flat(obs, h)
    assert all(torch.allclose(x, y, atol=1e-6) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("algorithm,profile", [("cen-mate", "paper"), ("mix-mate", "reference"), ("maa2c", "paper")])
def test_models_describe_themselves(runs, algorithm, profile):
    """Doc strings on the model, graph, inputs and outputs; `metadata_props` with the task,
    variant, role, agent, contract version and the manifest hash, the SHA-256 of the manifest
    file's bytes (format 2: the manifest holds no model hashes, so every model can carry it)."""
    _, bundle = runs[(algorithm, profile)]
    man = json.loads((bundle.path / MANIFEST_NAME).read_text())
    digest = sha256_bytes((bundle.path / MANIFEST_NAME).read_bytes())
    for m in man["models"]:
        model = onnx.load(str(bundle.path / m["file"]))
        onnx.checker.check_model(model, full_check=True)
        props = {p.key: p.value for p in model.metadata_props}
        want = {
            "mate.format": "mate-team-bundle",
            "mate.format_version": "2",
            "mate.task": "fake-grid-2ag",
            "mate.variant": man["variant"],
            "mate.role": m["role"],
            "mate.manifest_sha256": digest,
        }
        if "agent" in m:
            want["mate.agent"] = str(m["agent"])
        assert props == want, m["file"]
        assert set(props) <= set(METADATA_KEYS)
        assert m["role"].replace("_", " ").split()[-1] in model.graph.doc_string
        assert man["task"] in model.doc_string and "models/README.md" in model.doc_string
        for vi in list(model.graph.input) + list(model.graph.output):
            assert vi.doc_string and "float32 [batch" in vi.doc_string, (m["file"], vi.name)


def test_a_changed_model_or_checksum_list_is_refused(runs, tmp_path):
    import shutil

    _, bundle = runs[("mix-mate", "paper")]
    for case in ("model byte", "missing line", "extra line", "bad line", "no file"):
        copy = tmp_path / case.replace(" ", "-")
        shutil.copytree(bundle.path, copy)
        sums = copy / CHECKSUMS_NAME
        lines = sums.read_text().splitlines(keepends=True)
        if case == "model byte":
            data = bytearray((copy / "policy_0.onnx").read_bytes())
            data[-1] ^= 1
            (copy / "policy_0.onnx").write_bytes(bytes(data))
        elif case == "missing line":
            sums.write_text("".join(lines[1:]))
        elif case == "extra line":
            sums.write_text("".join(lines) + "0" * 64 + "  other.onnx\n")
        elif case == "bad line":
            sums.write_text(lines[0].replace("  ", " ", 1) + "".join(lines[1:]))
        else:
            sums.unlink()
        with pytest.raises(ExportError):
            load_manifest(copy)
    assert load_manifest(bundle.path).manifest["format_version"] == 2


def test_format_1_bundles_still_load():
    """The committed team in models/ is a format-1 bundle (model hashes in the manifest)."""
    bundle = load_manifest(Path(__file__).resolve().parents[3] / "models" / "lbf-8x8-2p-2f-mix-mate")
    assert bundle.manifest["format_version"] == 1 and len(bundle.models("policy")) == 2


def test_opsets_outside_the_range_are_clear_errors_and_its_ends_export(runs, tmp_path, capsys):
    from mate import cli

    run, _ = runs[("mix-mate", "paper")]
    for bad in (EXPORT_OPSETS.start - 1, EXPORT_OPSETS.stop, 99):
        with pytest.raises(ExportError, match=rf"opset {bad} is not supported: choose one of 9\.\.21"):
            export_run(run, tmp_path / f"b{bad}", opset=bad)
        assert not (tmp_path / f"b{bad}").exists()
    with pytest.raises(SystemExit) as exit_info:  # argparse rejects it before anything is read
        cli.main(["export", str(run), "--out", str(tmp_path / "cli"), "--opset", "99"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("mate: error:") and "--opset: 99 is out of range: must be between 9 and 21" in err
    assert "Traceback" not in err and err.count("\n") == 1
    agent, mate, cfg, _ = load_team(run)
    for opset in (EXPORT_OPSETS.start, EXPORT_OPSETS.stop - 1):
        bundle = export_run(run, tmp_path / f"ok{opset}", opset=opset)
        assert bundle.manifest["opset"] == opset
        for m in bundle.manifest["models"]:
            model = onnx.load(str(bundle.path / m["file"]))
            assert [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")] == [opset]
        env = fake_env.FakeEnvs.VecEnv("fake-grid-2ag", 2, seed=3)
        worst = parity_rollout(TorchTeam(agent, mate, cfg, 2), OnnxTeam(bundle, 2), env, 50, seed=3)
        assert worst["logits"] <= TOL and worst["embedding"] <= TOL, (opset, worst)


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_export_is_atomic(runs, tmp_path, monkeypatch):
    """A failure while writing (a full disk, here injected into the third model's save) or an
    interrupt leaves the existing bundle byte for byte and no temporary folder."""
    import errno

    import mate.export.onnx as export_mod

    run, _ = runs[("ind-mate", "paper")]
    out = tmp_path / "bundle"
    export_run(run, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real_save = onnx.save
    calls = {"n": 0}

    def full_disk(model, path, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_save(model, path, *args, **kwargs)

    monkeypatch.setattr(onnx, "save", full_disk)
    with pytest.raises(ExportError, match="cannot write the bundle .*No space left on device"):
        export_run(run, out, overwrite=True)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert _leftovers(tmp_path) == []

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(export_mod, "_describe_model", interrupted)
    with pytest.raises(KeyboardInterrupt):
        export_run(run, tmp_path / "new")
    assert not (tmp_path / "new").exists() and _leftovers(tmp_path) == []
    monkeypatch.undo()
    # a file where the folder should be is refused before any work
    (tmp_path / "file").write_text("x")
    with pytest.raises(ExportError, match="exists and is not a folder"):
        export_run(run, tmp_path / "file", overwrite=True)
    # an empty folder is filled; --force replaces a bundle whole
    (tmp_path / "empty").mkdir()
    export_run(run, tmp_path / "empty")
    export_run(run, out, overwrite=True)
    load_manifest(out)
    assert _leftovers(tmp_path) == []
