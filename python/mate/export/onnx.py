"""ONNX export of a trained team, and the torch-vs-onnxruntime parity check.

A *team bundle* is a folder with one ONNX model per agent policy, one per agent task encoder
(Ind/Mix-MATE) or a single joint encoder (Cen-MATE), the Mix-MATE mixing network, and
`manifest.json`. The contract (file names, tensor names and shapes, the acting loop, manifest
fields) is written down once, in `models/README.md`; `rust/mate-runtime` implements its other side.

Why one model per agent: each agent must be deployable on its own, deciding on its own observation
with its own recurrent state. The training networks store the agents' weights stacked along a
leading agent axis (`mate/algo/networks.py`), so export goes through a small wrapper that cuts agent `i` out
of the public module (every parameter sliced to `[i:i+1]` on that axis) and calls the module's own
`forward` with an agent axis of one. This uses no knowledge of the layers inside, only that every
parameter of a per-agent module carries the agent axis first (checked, with a clear error).

Models are exported with a batch of 3 (a batch-1 example can freeze the batch dimension), with a
dynamic `batch` axis on every input and output, as single files (no external-data sidecars), and
checked with `onnx.checker`. Each model describes itself: doc strings on the model, its graph and
every input and output, and `metadata_props` naming the task, variant, role, agent, contract
version and the bundle's manifest hash (`manifest_sha256`; the keys are in `models/README.md`).

A bundle appears whole or not at all: it is written into a temporary folder next to `out`, every
file fsynced, and renamed into place; a failure (a full disk, a bad opset, Ctrl-C) removes the
temporary folder and leaves an existing bundle as it was. `overwrite` (`--force`) replaces only a
previous bundle (`mate.export.bundle.replaceable_bundle_files`: no run lock, no file that is not
the bundle's), and `export_run` never writes into, onto or above the run folder it exports.
The folder and its files take the user's umask (0755/0644 under umask 022), not mkdtemp's 0700.

Speed: at acting sizes (batch 1, widths 64-128) ONNX Runtime's cost is per node and per weight
byte read, not arithmetic. Traced with its agent axis of one, a module's `baddbmm` layers become
3-D `MatMul` + `Add` wrapped in `Unsqueeze`/`Squeeze`, which ONNX Runtime cannot fuse into `Gemm`
(28 nodes per policy after its optimisations). So agent slices are traced on 2-D
`(batch, features)` tensors instead, with every `torch.baddbmm(bias, x, weight)` whose bias and
weight carry the agent axis of one and whose `x` is 2-D run as `torch.addmm(bias[0, 0], x, weight[0])` (`_AgentAxisDropped`): the same arithmetic,
one `Gemm` per layer, 17 nodes per policy and about 40% less time per call at batch 1. This again
needs no knowledge of the layers; a module that does not run that way (or gives other values) is
traced the 3-D way, as before.
"""

from __future__ import annotations

import contextlib
import copy
import datetime
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mate import envs
from mate.algo.maa2c import Maa2c
from mate.algo.mate import CenMate, MixMate, TaskEmbedding
from mate.config.train import TrainConfig
from mate.errors import ExportError
from mate.export.bundle import (
    BUNDLE_FORMAT,
    CHECKSUMS_NAME,
    DEFAULT_OPSET,
    EXPORT_OPSETS,
    FORMAT_NAME,
    MANIFEST_NAME,
    TeamBundle,
    checksums_text,
    load_manifest,
    manifest_bytes,
    replaceable_bundle_files,
    role_tensors,
    sha256_bytes,
    sha256_file,
)
from mate.training.checkpoint import load_checkpoint, resolve_checkpoint
from mate.training.loop import build_models
from mate.training.resume import check_env_spec, check_optimiser_state, load_weights

__all__ = ["check_opset", "export_run", "export_team", "load_team"]


EXPORT_BATCH = 3
"""Batch size of the export example: any size above 1 keeps the batch axis symbolic."""


def agent_slice(module: nn.Module, index: int, n: int) -> nn.Module:
    """A copy of a stacked per-agent module holding only agent `index` (agent axis of size 1)."""
    one = copy.deepcopy(module)
    for owner_name, owner in one.named_modules():
        for name, param in list(owner._parameters.items()):
            if param is None:
                continue
            if param.dim() == 0 or param.shape[0] != n:
                where = f"{owner_name}.{name}" if owner_name else name
                raise ExportError(
                    f"cannot cut agent {index} out of {type(module).__name__}: parameter {where} has shape "
                    f"{tuple(param.shape)}, expected a leading agent axis of {n}"
                )
            owner._parameters[name] = nn.Parameter(param.detach()[index : index + 1].clone(), requires_grad=False)
    return one.eval()


class _AgentAxisDropped(torch.overrides.TorchFunctionMode):
    """Run a one-agent slice (`agent_slice`) on 2-D tensors: `torch.baddbmm(bias, x, weight)` with
    `bias  # (1, 1, out)`, `weight  # (1, in, out)` and a 2-D `x  # (batch, in)` becomes
    `torch.addmm(bias[0, 0], x, weight[0])`, which exports as one ONNX `Gemm`. `chunk` along the
    last axis becomes a `split` with the sizes written out (the same views): the exporter loses
    the feature width after a `Gemm` and would otherwise compute the chunk bounds at run time
    (`Shape`, `Gather`, `Div`, `Slice` nodes). Any other call runs unchanged."""

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func is torch.baddbmm and not kwargs and len(args) == 3:
            bias, x, weight = args
            if x.dim() == 2 and weight.dim() == 3 and weight.shape[0] == 1 and bias.dim() == 3 and bias.shape[0] == 1:
                return torch.addmm(bias[0, 0], x, weight[0])
        if func in (torch.chunk, torch.Tensor.chunk) and len(args) == 2 and set(kwargs) <= {"dim"}:
            x, chunks = args
            dim = kwargs.get("dim", 0)
            if isinstance(x, torch.Tensor) and isinstance(chunks, int) and chunks > 0 and dim in (-1, x.dim() - 1):
                width = int(x.shape[-1])  # a constant of the graph (under tracing, a Python int)
                size = max(-(-width // chunks), 1)
                sizes = [size] * (width // size) + ([width % size] if width % size else [])
                return torch.split(x, sizes, dim=-1)
        return func(*args, **kwargs)


class _AgentModel(nn.Module):
    """Calls a one-agent slice either on 2-D tensors (`_AgentAxisDropped`, the fast graph) or, when
    the slice does not run that way, with the agent axis of one added and removed around it."""

    def __init__(self, module: nn.Module):
        super().__init__()
        self.module = module
        self.flat = False

    def call(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if self.flat:
            with _AgentAxisDropped():
                return tuple(self.module(x, h))
        return tuple(out.squeeze(0) for out in self.module(x.unsqueeze(0), h.unsqueeze(0)))

    def choose_flat(self, args: tuple[torch.Tensor, ...]) -> None:
        """Use the 2-D graph if it runs on `args` and gives the 3-D graph's values."""
        with torch.no_grad():
            self.flat = False
            reference = self(*args)
            self.flat = True
            try:
                flat = self(*args)
                self.flat = len(flat) == len(reference) and all(
                    a.shape == b.shape and torch.allclose(a, b, rtol=1e-5, atol=1e-6) for a, b in zip(flat, reference, strict=True)
                )
            except (RuntimeError, ValueError, TypeError, IndexError):
                self.flat = False


class PolicyModel(_AgentModel):
    """Agent `i`'s recurrent policy: (obs, task_embedding, state_in) → (logits, state_out)."""

    def __init__(self, actors: nn.Module, index: int, n: int, with_embedding: bool):
        super().__init__(agent_slice(actors, index, n))
        self.with_embedding = with_embedding

    def forward(self, obs: torch.Tensor, *rest: torch.Tensor) -> tuple[torch.Tensor, ...]:
        # obs  # (B, D); task_embedding  # (B, 2d); state_in  # (B, H)
        if self.with_embedding:
            emb, h = rest
            x = torch.cat([obs, emb], dim=-1)
        else:
            (h,) = rest
            x = obs
        return self.call(x, h)  # logits, state_out


class EncoderModel(_AgentModel):
    """Agent `i`'s task encoder: (obs, action one-hot, reward, state_in) → (μ, log σ², state_out).

    The input layout `[o, onehot(a), r]` is the one `TaskEmbedding.encoder_inputs` builds."""

    def __init__(self, encoders: nn.Module, index: int, n: int):
        super().__init__(agent_slice(encoders, index, n))

    def forward(self, obs, action, reward, h):
        # obs  # (B, D); action  # (B, K) one-hot; reward  # (B, 1); state_in  # (B, He)
        return self.call(torch.cat([obs, action, reward], dim=-1), h)  # mu, logvar, state_out


class JointEncoderModel(_AgentModel):
    """Cen-MATE's single encoder on the joint transition (team level, not decentralised)."""

    def __init__(self, encoders: nn.Module):
        super().__init__(agent_slice(encoders, 0, 1))

    def forward(self, obs, action, reward, h):
        # obs  # (B, N, D); action  # (B, N, K) one-hot; reward  # (B, N); state_in  # (B, He)
        # `flatten(1)` is one ONNX `Flatten`; `reshape(b, -1)` would compute the shape at run time
        return self.call(torch.cat([obs.flatten(1), action.flatten(1), reward], dim=-1), h)


class MixerModel(nn.Module):
    """Mix-MATE mixing weights over agents from the joint observation."""

    def __init__(self, mate: MixMate):
        super().__init__()
        self.mate = copy.deepcopy(mate).eval()

    def forward(self, obs):
        # obs  # (B, N, D) → mixing_weights  # (B, N)
        return self.mate.mixing_weights(obs)


# What each tensor of the contract is, written into the models as doc strings.
_TENSOR_DOCS = {
    "obs": "the agent's observation",
    "task_embedding": "the agent's task embedding [mu, log sigma^2] from its task encoder (zeros, the prior, at an episode's start)",
    "state_in": "recurrent (GRU) state carried from the previous step; zeros at an episode's start",
    "logits": "unnormalised action scores: act with argmax (greedy) or a sample of softmax(logits)",
    "state_out": "recurrent state to feed as state_in at the next step",
    "action": "one-hot of the action taken",
    "reward": "the raw environment reward received",
    "mu": "posterior mean of the task latent",
    "logvar": "posterior log-variance of the task latent",
    "mixing_weights": "Mix-MATE mixing weights over agents (softmax over the agent axis; analysis only)",
}


_JOINT_DOCS = {
    "obs": "every agent's observation",
    "action": "one-hot of every agent's action",
    "reward": "every agent's raw environment reward",
}


_ROLE_DOCS = {
    "policy": "agent {agent}'s recurrent policy: (obs, [task_embedding,] state_in) -> (logits, state_out)",
    "encoder": "agent {agent}'s task encoder on its own transition: (obs, action, reward, state_in) -> (mu, logvar, state_out)",
    "joint_encoder": "the team's single task encoder on the joint transition (not decentralised): "
    "(obs, action, reward, state_in) -> (mu, logvar, state_out)",
    "mixer": "the Mix-MATE mixer (mixing network): obs -> mixing_weights (analysis only; acting does not use it)",
}


def _describe_model(path: Path, entry: dict[str, Any], manifest: dict[str, Any], bundle_hash: str) -> None:
    """Give the model file at `path` its doc strings and `metadata_props`, check it, save it."""
    import onnx

    role, agent = entry["role"], entry.get("agent")
    model = onnx.load(str(path), load_external_data=False)
    what = _ROLE_DOCS[role].format(agent=agent)
    model.graph.doc_string = f"{what[0].upper()}{what[1:]}"
    model.doc_string = (
        f"{manifest['variant']} team for {manifest['task']} ({manifest['algorithm']}, {manifest['n_agents']} agents): {what}. "
        f"A model of a mate-team-bundle v{manifest['format_version']}; its manifest.json and the contract "
        "(models/README.md of the MATE-RL repository) describe the acting loop."
    )
    specs = {t["name"]: t for t in entry["inputs"] + entry["outputs"]}
    for vi in list(model.graph.input) + list(model.graph.output):
        spec = specs[vi.name]
        doc = (_JOINT_DOCS if role in ("joint_encoder", "mixer") else {}).get(vi.name, _TENSOR_DOCS[vi.name])
        vi.doc_string = f"{doc}; float32 [{', '.join(str(d) for d in spec['shape'])}]"
    props = {
        "mate.format": manifest["format"],
        "mate.format_version": str(manifest["format_version"]),
        "mate.task": manifest["task"],
        "mate.variant": manifest["variant"],
        "mate.role": role,
        **({"mate.agent": str(agent)} if agent is not None else {}),
        "mate.manifest_sha256": bundle_hash,
    }
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))


def check_opset(opset: int) -> int:
    """`opset` if `mate export` writes it, else an `ExportError` naming the range."""
    if isinstance(opset, bool) or not isinstance(opset, int) or opset not in EXPORT_OPSETS:
        raise ExportError(
            f"ONNX opset {opset!r} is not supported: choose one of {EXPORT_OPSETS.start}..{EXPORT_OPSETS.stop - 1} (default {DEFAULT_OPSET})"
        )
    return opset


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


_STALE_SECONDS = 3600


def _check_out_and_run(out: Path, run_dir: Path) -> None:
    """Refuse an output folder that is the run folder being exported, contains it or is inside it.

    `run_dir` is the run folder or its checkpoint file. Compared as real paths, so a relative
    path or a symbolic link to the same folder is caught too."""
    run = Path(os.path.realpath(run_dir))
    if run.is_file():
        run = run.parent
    target = Path(os.path.realpath(out))
    fix = "write the bundle to a folder outside the run, e.g. models/NAME"
    if target == run:
        raise ExportError(f"--out {out} is the run folder being exported; {fix}")
    if run.is_relative_to(target):
        raise ExportError(f"--out {out} contains the run folder {run_dir}; {fix}")
    if target.is_relative_to(run):
        raise ExportError(f"--out {out} is inside the run folder {run_dir}; {fix}")


def _existing_bundle(out: Path, overwrite: bool) -> list[str]:
    """The files of what `out` holds now, which publishing replaces: none for a missing or empty
    folder; with `overwrite`, the files of a previous bundle (`replaceable_bundle_files`, which
    refuses anything else); without it, an error."""
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise ExportError(f"output {out} exists and is not a folder")
    if not out.exists():
        return []
    files = replaceable_bundle_files(out) if overwrite else []
    if not overwrite and any(out.iterdir()):
        raise ExportError(f"output folder {out} exists and is not empty; pass --force to replace it")
    return files


def _prepare_out(out: Path, overwrite: bool) -> None:
    """Fail early on an output that cannot be written, and clear what killed exports left."""
    _existing_bundle(out, overwrite)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ExportError(f"cannot create {out.parent}: {err.strerror or err}") from None
    now = time.time()
    for stale in out.parent.glob(f".{out.name}.tmp-*"):
        try:
            if stale.is_dir() and not stale.is_symlink() and now - stale.stat().st_mtime > _STALE_SECONDS:
                shutil.rmtree(stale, ignore_errors=True)
        except OSError:
            pass


def _publish(tmp: Path, out: Path, overwrite: bool) -> None:
    """Move the finished bundle folder `tmp` to `out` (fsynced first), replacing `out` if allowed.

    `out` is checked again first (it may have changed during the export): only a previous bundle
    is replaced. The old folder is renamed aside, the new one renamed into place (the old one
    renamed back if that fails), and then only the old bundle's own files are removed; should
    anything else have appeared in it meanwhile, the old folder is left beside `out` as
    `.NAME.old-*` rather than deleted."""
    for f in tmp.iterdir():
        _fsync(f)
    _fsync(tmp)
    old_files = _existing_bundle(out, overwrite)
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / out.name)
    try:
        os.replace(tmp, out)
    except OSError:
        if old is not None:
            os.replace(old / out.name, out)
            old.rmdir()
        raise
    if old is not None:
        with contextlib.suppress(OSError):
            for name in old_files:
                (old / out.name / name).unlink()
            (old / out.name).rmdir()
            old.rmdir()
    _fsync(out.parent)


def runtime_semantics(cfg: TrainConfig, mate: TaskEmbedding | None) -> dict[str, str]:
    """How the encoder state and embedding evolve when acting, as `evaluate()` runs the team.

    Evaluation (either profile) encodes each transition right after the env step. The encoder
    state is carried through the episode (paper) or restarted from zeros every step (the released
    code's Ind/Mix); Cen-MATE always carries it in evaluation. After an episode ends the next
    episode starts from the prior embedding (paper) or keeps the last one (released alignment).
    """
    if mate is None:
        return {"encoder_state": "none", "embedding_after_done": "prior"}
    prof = cfg.profile_settings
    carried = prof.encoder_state == "carried" or isinstance(mate, CenMate)
    return {
        "encoder_state": "carried" if carried else "reset_every_step",
        "embedding_after_done": "kept" if prof.embedding_alignment == "reference" else "prior",
    }


def _export_one(model: nn.Module, args: tuple[torch.Tensor, ...], path: Path, inputs: list[dict], outputs: list[dict], opset: int) -> None:
    names_in = [i["name"] for i in inputs]
    names_out = [o["name"] for o in outputs]
    axes = {name: {0: "batch"} for name in names_in + names_out}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            model,
            args,
            str(path),
            input_names=names_in,
            output_names=names_out,
            dynamic_axes=axes,
            opset_version=opset,
            dynamo=False,
            do_constant_folding=True,
        )
    _check_model(path, inputs, outputs)


def _check_model(path: Path, inputs: list[dict], outputs: list[dict]) -> None:
    """Pin the declared shapes to the contract, then require a single file and the ONNX checker.

    The TorchScript exporter sometimes leaves a fixed output width symbolic (a name such as
    `Squeezestate_out_dim_1`); such a dimension is replaced by the contract's number, while a
    number that disagrees with the contract is an error."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    for init in model.graph.initializer:
        if init.data_location == onnx.TensorProto.EXTERNAL:
            raise ExportError(f"{path.name}: initializer {init.name} is stored as external data; bundles must be single files")
    for kind, got, want in (("input", model.graph.input, inputs), ("output", model.graph.output, outputs)):
        names = [vi.name for vi in got]
        if names != [w["name"] for w in want]:
            raise ExportError(f"{path.name}: exported {kind} names {names} differ from the contract {[w['name'] for w in want]}")
        for vi, w in zip(got, want, strict=True):
            dims = vi.type.tensor_type.shape.dim
            if len(dims) != len(w["shape"]):
                raise ExportError(f"{path.name}: {kind} {vi.name} has rank {len(dims)}, the contract says {w['shape']}")
            for dim, size in zip(dims, w["shape"], strict=True):
                if isinstance(size, str):
                    dim.dim_param = size
                elif dim.HasField("dim_value") and dim.dim_value != size:
                    raise ExportError(f"{path.name}: {kind} {vi.name} has size {dim.dim_value} where the contract says {size}")
                else:
                    dim.dim_value = size
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))


def _umask() -> int:
    """The process's umask (reading it means setting it: set back at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def export_team(
    agent: Maa2c,
    mate: TaskEmbedding | None,
    cfg: TrainConfig,
    out: str | Path,
    *,
    provenance: dict[str, Any],
    opset: int = DEFAULT_OPSET,
    overwrite: bool = False,
) -> TeamBundle:
    """Write the bundle of `agent` (+ `mate`) into the folder `out` and return it.

    Written atomically (see the module doc): `out` is either the complete new bundle afterwards,
    or untouched."""
    check_opset(opset)
    out = Path(out)
    _prepare_out(out, overwrite)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it 0700; the bundle takes the user's umask
        _write_bundle(agent, mate, cfg, tmp, provenance=provenance, opset=opset)
        _publish(tmp, out, overwrite)
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        where = err.filename or out
        raise ExportError(f"cannot write the bundle {out}: {where}: {err.strerror or err}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return load_manifest(out)  # read back: the hashes are checked once more, as a reader will


def _write_bundle(
    agent: Maa2c, mate: TaskEmbedding | None, cfg: TrainConfig, out: Path, *, provenance: dict[str, Any], opset: int
) -> dict[str, Any]:
    """Export every model into the (new, empty) folder `out`, describe them, write the manifest."""
    n, d, k = agent.n_agents, agent.obs_dim, agent.n_actions
    h, emb_dim = agent.cfg.actor_hidden, agent.emb_dim
    he = mate.cfg.encoder_hidden if mate is not None else 0
    latent = mate.latent_dim if mate is not None else 0
    b = EXPORT_BATCH
    gen = torch.Generator().manual_seed(0)

    def rand(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=gen)

    entries: list[dict[str, Any]] = []

    def add(role: str, agent_index: int | None, file: str, model: nn.Module, args, inputs, outputs) -> None:
        if isinstance(model, _AgentModel):
            model.choose_flat(args)
        _export_one(model.eval(), args, out / file, inputs, outputs, opset)
        entry: dict[str, Any] = {"role": role, "file": file}
        if agent_index is not None:
            entry["agent"] = agent_index
        entry.update(inputs=inputs, outputs=outputs)
        entries.append(entry)

    sizes = {
        "n_agents": n,
        "obs_dim": d,
        "n_actions": k,
        "actor_hidden": h,
        "encoder_hidden": he,
        "latent_dim": latent,
        "embedding_dim": emb_dim,
    }

    def export(role: str, agent_index: int | None, file: str, model: nn.Module) -> None:
        inputs, outputs = role_tensors(role, sizes)
        args = tuple(rand(*(b if dim == "batch" else dim for dim in t["shape"])) for t in inputs)
        add(role, agent_index, file, model, args, inputs, outputs)

    with torch.no_grad():
        for i in range(n):
            export("policy", i, f"policy_{i}.onnx", PolicyModel(agent.actors, i, n, bool(emb_dim)))
        if isinstance(mate, CenMate):
            export("joint_encoder", None, "encoder.onnx", JointEncoderModel(mate.encoders))
        elif mate is not None:
            for i in range(n):
                export("encoder", i, f"encoder_{i}.onnx", EncoderModel(mate.encoders, i, n))
        if isinstance(mate, MixMate):
            export("mixer", None, "mixer.onnx", MixerModel(mate))

    variant = mate.variant if mate is not None else "none"
    manifest: dict[str, Any] = {
        "format": FORMAT_NAME,
        "format_version": BUNDLE_FORMAT,
        "task": cfg.task,
        "algorithm": cfg.algorithm,
        "variant": variant,
        "decentralised": not isinstance(mate, CenMate),
        **sizes,
        "opset": opset,
        "runtime": runtime_semantics(cfg, mate),
        "models": entries,
        "provenance": provenance,
    }
    info = envs.find_task(cfg.task)
    if info is not None and info.definition is not None:
        # a task of a task file: the bundle carries its definition, so it plays without the file
        manifest["task_definition"] = json.loads(info.definition)
    # format 2: the manifest holds no model hashes, so every model can carry the hash of its bytes;
    # the models' own hashes go into SHA256SUMS beside it
    text = manifest_bytes(manifest)
    bundle_hash = sha256_bytes(text)
    for entry in entries:
        _describe_model(out / entry["file"], entry, manifest, bundle_hash)
    (out / MANIFEST_NAME).write_bytes(text)
    (out / CHECKSUMS_NAME).write_text(checksums_text({e["file"]: sha256_file(out / e["file"]) for e in entries}), encoding="utf-8")
    return manifest


def load_team(run_dir: str | Path) -> tuple[Maa2c, TaskEmbedding | None, TrainConfig, dict[str, Any]]:
    """The networks of a run's checkpoint (eval mode), its config and the checkpoint payload."""
    ckpt = load_checkpoint(run_dir)
    cfg = TrainConfig.from_dict(ckpt["config"])
    spec = ckpt["env_spec"]
    registered = envs.find_task(cfg.task)
    if registered is not None:  # a task of an unregistered task file is taken as the checkpoint says
        have = {"n_agents": registered.n_agents, "obs_dim": registered.obs_dim, "n_actions": registered.n_actions}
        check_env_spec(spec, cfg.task, have, f"the checkpoint of {run_dir}")
    agent, mate = build_models(cfg, spec["n_agents"], spec["obs_dim"], spec["n_actions"])
    load_weights(agent, ckpt["agent"], f"the agent of {run_dir}", ExportError)
    check_optimiser_state(agent.optimiser, ckpt["optimiser"], f"the optimiser of {run_dir}'s checkpoint", ExportError)
    if mate is not None:
        if ckpt.get("mate") is None:
            raise ExportError(f"checkpoint of {run_dir} uses {cfg.algorithm} but holds no MATE weights")
        load_weights(mate, ckpt["mate"], f"MATE of {run_dir}", ExportError)
        if mate.optimiser is not None and ckpt.get("mate_optimiser") is not None:
            check_optimiser_state(mate.optimiser, ckpt["mate_optimiser"], f"the MATE optimiser of {run_dir}'s checkpoint", ExportError)
    return agent.eval(), (mate.eval() if mate is not None else None), cfg, ckpt


def export_run(run_dir: str | Path, out: str | Path, *, opset: int = DEFAULT_OPSET, overwrite: bool = False) -> TeamBundle:
    """Export the team of a training run folder (or checkpoint file) into the bundle folder `out`."""
    check_opset(opset)
    _check_out_and_run(Path(out), Path(run_dir))
    _prepare_out(Path(out), overwrite)  # before the checkpoint is read: fail in a second, not a minute
    ckpt_path = resolve_checkpoint(run_dir)
    agent, mate, cfg, ckpt = load_team(ckpt_path)
    import mate as mate_pkg

    provenance = {
        "run": str(Path(run_dir)),
        "checkpoint_sha256": sha256_file(ckpt_path),
        "step": int(ckpt["counters"]["global_step"]),
        "profile": cfg.profile,
        "config": cfg.to_dict(),
        "exported_at": datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat(),
        "torch": torch.__version__.split("+")[0],
        "mate": getattr(mate_pkg, "__version__", "unknown"),
    }
    return export_team(agent, mate, cfg, out, provenance=provenance, opset=opset, overwrite=overwrite)
