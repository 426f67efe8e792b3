"""`checkpoint`: damaged, crafted and strange checkpoint files, used through `mate train --resume`,
`mate export` and `mate fine-tune --from`.

Every damage is applied to a copy of a finished tiny MAA2C run's `checkpoint.pt` (LBF 8x8, 1000
steps): bit flips at seeded offsets, truncations, empty, zero-filled, garbage, a malicious pickle
(it would create a marker file if unpickled), payloads decoded with
`mate.training.checkpoint.read_checkpoint`, modified and re-encoded with `encode_checkpoint` (so the
hash is right and only the schema check can refuse them), links, a FIFO, a folder, a 3.9 GB sparse
file (peak RSS of the process measured: more than 1 GB for a file that fails its hash is
'wrong'). Every case expects a clean refusal (except a link to a sound checkpoint), and then the
run folder must be exactly as it was, no bundle or fine-tune folder may be left behind, and the
marker file must not exist.
"""

from __future__ import annotations

import hashlib
import math
import os
import pickle
import random
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

from probelib import core
from probelib.core import MATE, Case, Result, Watch, Work

CKPT = "checkpoint.pt"
RSS_LIMIT_KB = 1 << 20  # 1 GiB


class _Evil:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (os.system, (f"touch {self.marker}",))


def _codec() -> tuple[Callable[[Path], dict], Callable[[dict], bytes]]:
    from mate.training.checkpoint import encode_checkpoint, read_checkpoint

    return read_checkpoint, encode_checkpoint


def _crafted(fn: Callable[[dict], None]) -> Callable[[Path, Path], None]:
    def damage(path: Path, d: Path) -> None:  # noqa: ARG001
        read, encode = _codec()
        payload = read(path)
        fn(payload)
        path.write_bytes(encode(payload))

    return damage


def _first_tensor_key(section: dict) -> str:
    return sorted(section)[0]


def _set(path: list[Any], value: Any) -> Callable[[dict], None]:
    def fn(p: dict) -> None:
        obj = p
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value

    return fn


def _del(path: list[Any]) -> Callable[[dict], None]:
    def fn(p: dict) -> None:
        obj = p
        for k in path[:-1]:
            obj = obj[k]
        del obj[path[-1]]

    return fn


def _weights(how: str) -> Callable[[dict], None]:
    def fn(p: dict) -> None:
        import torch

        agent = p["agent"]
        key = next(k for k in sorted(agent) if agent[k].is_floating_point() and agent[k].numel() > 1)
        t = agent[key].clone()
        if how == "nan":
            t.view(-1)[0] = math.nan
        elif how == "inf":
            t.view(-1)[: t.numel() // 2] = math.inf
        elif how == "-inf-all":
            t.fill_(-math.inf)
        elif how == "shape":
            t = torch.zeros(*[s + 1 for s in t.shape])
        elif how == "dtype":
            t = t.double()
        elif how == "scalar":
            t = torch.tensor(1.0)
        elif how == "huge":
            t = t * 1e38
        agent[key] = t

    return fn


def _swap(a: str, b: str) -> Callable[[dict], None]:
    def fn(p: dict) -> None:
        p[a], p[b] = p[b], p[a]

    return fn


def _counters_updates_consistent(step: int) -> Callable[[dict], None]:
    def fn(p: dict) -> None:
        per = p["config"]["maa2c"]["num_envs"] * p["config"]["maa2c"]["n_steps"]
        p["counters"]["global_step"] = step
        p["counters"]["updates"] = step // per

    return fn


def _optimiser_garbage(p: dict) -> None:
    p["optimiser"]["state"] = {0: {"step": "x", "exp_avg": 5}}


def _optimiser_wrong_shapes(p: dict) -> None:
    import torch

    for st in p["optimiser"]["state"].values():
        for k, v in list(st.items()):
            if isinstance(v, torch.Tensor) and v.dim() > 0:
                st[k] = torch.zeros(3)


def _env_state_garbage(p: dict) -> None:
    p["env"]["train"] = p["env"]["train"][:1]


def _env_state_pos(p: dict) -> None:
    p["env"]["train"][0]["env"]["players"][0]["pos"] = [1000, 1000]


def _env_rng_garbage(p: dict) -> None:
    p["env"]["rng"] = b"not json"


def _torch_rng_garbage(p: dict) -> None:
    import torch

    p["rng"]["torch"] = torch.zeros(3, dtype=torch.uint8)


def _numpy_rng_garbage(p: dict) -> None:
    p["rng"]["numpy"] = ("MT19937", [1, 2, 3], 0, 0, 0.0)


def _python_rng_garbage(p: dict) -> None:
    p["rng"]["python"] = (3, (1, 2), None)


def _rollout_shape(p: dict) -> None:
    import torch

    p["rollout"]["obs"] = torch.zeros(1, 1, 1)


def _rollout_embedding(p: dict) -> None:
    p["rollout"]["embedding"] = {"emb": 5}


def _mate_for_maa2c(p: dict) -> None:
    p["mate"] = dict(p["agent"])


def _logs_negative(p: dict) -> None:
    for k in p["logs"]["sizes"]:
        p["logs"]["sizes"][k] = -5


def _logs_huge(p: dict) -> None:
    for k in p["logs"]["sizes"]:
        p["logs"]["sizes"][k] = 2**62


def _agent_missing_key(p: dict) -> None:
    del p["agent"][_first_tensor_key(p["agent"])]


def _agent_extra_key(p: dict) -> None:
    import torch

    p["agent"]["surprise.weight"] = torch.zeros(2)


def _summary_list(p: dict) -> None:
    p["summary"] = [1, 2]


def _config_list(p: dict) -> None:
    p["config"] = [p["config"]]


def _deep_nesting_file(path: Path, d: Path) -> None:  # noqa: ARG001
    """A payload nested 5000 lists deep, hashed right. Built by splicing the nesting into the
    JSON of an encoded payload: the encoder itself (like mate train) cannot write one."""
    read, encode = _codec()
    payload = read(path)
    payload["extra_deep"] = 0
    data = encode(payload)
    i = data.index(b"\n") + 1  # after the magic line
    j = data.index(b"\n", i) + 1  # after the hash line
    body = data[j:]
    (n,) = struct.unpack("<Q", body[:8])
    structure, blob = body[8 : 8 + n], body[8 + n :]
    deep = structure.replace(b'"extra_deep":0', b'"extra_deep":' + b"[" * 5000 + b"0" + b"]" * 5000, 1)
    assert deep != structure
    body = struct.pack("<Q", len(deep)) + deep + blob
    path.write_bytes(data[:i] + b"sha256:" + hashlib.sha256(body).hexdigest().encode() + b"\n" + body)


CRAFTED: list[tuple[str, Callable[[dict], None]]] = [
    ("counters=[]", _set(["counters"], [])),
    ("global_step='x'", _set(["counters", "global_step"], "x")),
    ("global_step=-5", _set(["counters", "global_step"], -5)),
    ("global_step-consistent-past-budget", _counters_updates_consistent(10**6)),
    ("global_step-not-updates-x-batch", _set(["counters", "global_step"], 950)),
    ("updates=True", _set(["counters", "updates"], True)),
    ("finished='yes'", _set(["counters", "finished"], "yes")),
    ("recent=['x']", _set(["counters", "recent"], ["x"])),
    ("swap agent<->optimiser", _swap("agent", "optimiser")),
    ("config.task=mpe-navigation-pen1", _set(["config", "task"], "mpe-navigation-pen1")),
    ("config.task=nope", _set(["config", "task"], "nope")),
    (
        "config.task+env_spec.task=lbf-8x8-4p-4f",
        lambda p: (_set(["config", "task"], "lbf-8x8-4p-4f")(p), _set(["env_spec", "task"], "lbf-8x8-4p-4f")(p)),
    ),
    ("env_spec.n_agents=3", _set(["env_spec", "n_agents"], 3)),
    ("env_spec.obs_dim=2**40", _set(["env_spec", "obs_dim"], 2**40)),
    ("config.maa2c.num_envs=11", _set(["config", "maa2c", "num_envs"], 11)),
    ("config.maa2c.actor_hidden=64", _set(["config", "maa2c", "actor_hidden"], 64)),
    ("config.maa2c.lr=-1", _set(["config", "maa2c", "lr"], -1.0)),
    ("config.algorithm=mix-mate", _set(["config", "algorithm"], "mix-mate")),
    ("config.unknown-key", _set(["config", "surprise"], 1)),
    ("config=list", _config_list),
    ("weights NaN", _weights("nan")),
    ("weights +inf", _weights("inf")),
    ("weights -inf all", _weights("-inf-all")),
    ("weight shape changed", _weights("shape")),
    ("weight dtype float64", _weights("dtype")),
    ("agent missing key", _agent_missing_key),
    ("agent extra key", _agent_extra_key),
    ("mate weights for maa2c", _mate_for_maa2c),
    ("optimiser state garbage", _optimiser_garbage),
    ("optimiser state wrong shapes", _optimiser_wrong_shapes),
    ("missing key rng", _del(["rng"])),
    ("missing key env", _del(["env"])),
    ("missing key agent", _del(["agent"])),
    ("extra top-level key", _set(["surprise"], {"a": 1})),
    ("env.train one state", _env_state_garbage),
    ("env.train position off grid", _env_state_pos),
    ("env.rng garbage", _env_rng_garbage),
    ("rng.torch garbage", _torch_rng_garbage),
    ("rng.numpy garbage", _numpy_rng_garbage),
    ("rollout.obs shape", _rollout_shape),
    ("rollout.embedding garbage", _rollout_embedding),
    ("logs sizes negative", _logs_negative),
    ("summary=list", _summary_list),
]


def _bitflip(offset_fn: Callable[[int], int]) -> Callable[[Path, Path], None]:
    def damage(path: Path, d: Path) -> None:  # noqa: ARG001
        data = bytearray(path.read_bytes())
        off = offset_fn(len(data))
        data[off] ^= 0x10
        path.write_bytes(bytes(data))

    return damage


def _truncate(length_fn: Callable[[int], int]) -> Callable[[Path, Path], None]:
    def damage(path: Path, d: Path) -> None:  # noqa: ARG001
        data = path.read_bytes()
        path.write_bytes(data[: length_fn(len(data))])

    return damage


def _replace(make: Callable[[Path, Path], None]) -> Callable[[Path, Path], None]:
    def damage(path: Path, d: Path) -> None:
        path.unlink()
        make(path, d)

    return damage


def _evil_pickle(path: Path, d: Path) -> None:
    path.write_bytes(pickle.dumps({"config": _Evil(str(d / "PWNED"))}, protocol=2))


def _evil_zip(path: Path, d: Path) -> None:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("archive/data.pkl", pickle.dumps(_Evil(str(d / "PWNED")), protocol=2))
        z.writestr("archive/version", "3\n")
    path.write_bytes(buf.getvalue())


def _evil_after_magic(path: Path, d: Path) -> None:
    data = path.read_bytes()
    head = data.split(b"\n", 2)
    path.write_bytes(head[0] + b"\n" + head[1] + b"\n" + pickle.dumps(_Evil(str(d / "PWNED"))))


def _damages(rng: random.Random) -> list[tuple[str, Callable[[Path, Path], None], str]]:
    out: list[tuple[str, Callable[[Path, Path], None], str]] = []
    fixed = {
        "magic": lambda n: 3,
        "version": lambda n: 16,
        "hash-line": lambda n: 30,
        "length-field": lambda n: 90,
        "json": lambda n: 200,
        "last-byte": lambda n: n - 1,
    }
    for name, fn in fixed.items():
        out.append((f"bitflip-{name}", _bitflip(fn), "error"))
    for frac in sorted(rng.sample(range(5, 995), 4)):
        out.append((f"bitflip-at-{frac / 10:.1f}%", _bitflip(lambda n, f=frac: n * f // 1000), "error"))
    for name, fn in {
        "empty": lambda n: 0,
        "10-bytes": lambda n: 10,
        "header-only": lambda n: 17,
        "header+hash": lambda n: 90,
        "half": lambda n: n // 2,
        "minus-1": lambda n: n - 1,
    }.items():
        out.append((f"truncate-{name}", _truncate(fn), "error"))
    out.append(("zero-filled", lambda p, d: p.write_bytes(bytes(p.stat().st_size)), "error"))
    out.append(("garbage", lambda p, d: p.write_bytes(random.Random(1).randbytes(p.stat().st_size)), "error"))
    out.append(("appended-bytes", lambda p, d: p.write_bytes(p.read_bytes() + b"extra"), "error"))
    out.append(("malicious-pickle", _evil_pickle, "error"))
    out.append(("malicious-torch-zip", _evil_zip, "error"))
    out.append(("pickle-after-magic", _evil_after_magic, "error"))
    out.append(
        ("format-2-header", lambda p, d: p.write_bytes(p.read_bytes().replace(b"MATE-CHECKPOINT 3", b"MATE-CHECKPOINT 2", 1)), "error")
    )
    for name, fn in CRAFTED:
        out.append((f"crafted-{name}", _crafted(fn), "error"))
    out.append(("crafted-structure nested 5000 deep", _deep_nesting_file, "error"))
    out.append(("link-to-dev-zero", _replace(lambda p, d: os.symlink("/dev/zero", p)), "error"))
    out.append(("link-dangling", _replace(lambda p, d: os.symlink(d / "nothing", p)), "error"))
    out.append(
        ("link-to-sound-copy", _replace(lambda p, d: (os.rename(d / "keep.pt", d / "sound.pt"), os.symlink(d / "sound.pt", p))), "any")
    )
    out.append(("fifo", _replace(lambda p, d: os.mkfifo(p)), "error"))
    out.append(("directory", _replace(lambda p, d: p.mkdir()), "error"))
    out.append(("sparse-3.9GB", _replace(lambda p, d: core.sparse_file(p, 3_900_000_000)), "error"))
    out.append(
        (
            "sparse-3.9GB-real-header",
            _replace(lambda p, d: (p.write_bytes((d / "keep.pt").read_bytes()[:90]), os.truncate(p, 3_900_000_000))),
            "error",
        )
    )
    out.append(("sparse-5GB", _replace(lambda p, d: core.sparse_file(p, 5 << 30)), "error"))
    return out


CONSUMERS = {
    "resume": lambda run, d: [MATE, "train", "--resume", str(run), "--steps", "1500", "--no-progress"],
    "export": lambda run, d: [MATE, "export", str(run), "--out", str(d / "bundle")],
    "fine-tune": lambda run, d: [
        MATE, "fine-tune", "--from", str(run), "--task", "lbf-10x10-2p-2f-coop", "--steps", "100", "--run-dir", str(d / "ft"),
        "--no-progress", "--no-tensorboard", "--eval-episodes", "1",
    ],
}  # fmt: skip


def _config_sans_budget(run_dir: Path) -> object:
    import json

    try:
        data = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError) as err:
        return f"unreadable: {err}"
    if isinstance(data, dict):
        data.pop("total_steps", None)
    return data


def _runner(work: Work, damage: Callable[[Path, Path], None], consumer: str, expected: str) -> Callable[[Case], Result]:
    def go(case: Case) -> Result:
        d = work.case_dir(case.id)
        try:
            run_dir = core.copy_tree(core.maa2c_run(work), d / "run")
            (d / "keep.pt").write_bytes((run_dir / CKPT).read_bytes())
            damage(run_dir / CKPT, d)
            config_before = _config_sans_budget(run_dir)
            watch = Watch(protected=[run_dir], ignore={"config.json"})
            argv = CONSUMERS[consumer](run_dir, d)
            p = core.run(argv, cwd=d, timeout=60)
            res = core.classify(p, expected)
            if (d / "PWNED").exists():
                return Result("wrong", f"the pickle ran: {d / 'PWNED'} was created; {res.detail[:200]}")
            if p.maxrss_kb > RSS_LIMIT_KB and "sparse" in case.id:
                return Result("wrong", f"peak RSS {p.maxrss_kb / 1024:.0f} MB reading a file that fails its hash; {res.detail[:200]}")
            if res.outcome == "clean":
                loss = watch.check() or (
                    None if _config_sans_budget(run_dir) == config_before else "config.json changed beyond its step budget"
                )
                if loss:
                    return Result("wrong", f"refused, but the run folder changed: {loss}; {res.detail[:200]}")
                left = sorted(x.name for x in d.iterdir() if x.name not in ("run", "keep.pt", "sound.pt"))
                if left and "training stopped at step" not in p.text:  # a refusal, not a run that failed
                    return Result("wrong", f"refused, but left {left} behind; {res.detail[:200]}")
            if res.outcome == "accepted" and consumer == "resume":
                ck = run_dir / CKPT
                if not ck.exists():
                    return Result("wrong", "resume exited 0 but left no checkpoint")
            return Result(res.outcome, f"{res.detail} (peak RSS {p.maxrss_kb // 1024} MB)")
        finally:
            work.done(d)

    return go


def cases(work: Work, rng: random.Random) -> list[Case]:
    out = []
    all_consumers = list(CONSUMERS)
    for name, damage, expected in _damages(rng):
        if name.startswith("crafted-"):
            # the schema's cases: through both readers, and a few through fine-tune too
            consumers = ["resume"]
            if rng.random() < 0.5 or "weight" in name or "mate" in name or "algorithm" in name:
                consumers.append("export")
            if rng.random() < 0.1 or name in (
                "crafted-weights NaN",
                "crafted-config.task=mpe-navigation-pen1",
                "crafted-env_spec.n_agents=3",
            ):
                consumers.append("fine-tune")
        elif name.startswith(("sparse", "malicious", "fifo")):
            consumers = all_consumers
        else:
            # the codec's cases: every reader shares it; a seeded rotation of one or two readers
            consumers = sorted(rng.sample(all_consumers, rng.choice((1, 2))), key=all_consumers.index)
        for consumer in consumers:
            cid = f"{consumer}:{name}"
            cmd = core.shell_quote(CONSUMERS[consumer](Path("RUN"), Path("CASE")))
            out.append(
                Case(
                    cid,
                    "checkpoint",
                    f"{cmd}  # checkpoint.pt: {name}",
                    expected,
                    _runner(work, damage, consumer, expected),
                    4,
                    serial="sparse" in name,
                )
            )
    return out
