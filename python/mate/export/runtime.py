"""Finding the Rust runtime from Python: the ``mate-rt`` binary and the ONNX Runtime library it
loads (no torch). ``mate rt ARGS...`` runs ``mate-rt ARGS...`` through these, so a user of the
Python package reaches the Rust runtime without knowing where cargo put it or setting
``ORT_DYLIB_PATH``; ``mate analyse`` finds its binary the same way.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from pathlib import Path

from mate.errors import ExportError
from mate.files import REPO_ROOT, repo_hint, shown_path

__all__ = ["BUILD_HINT", "find_mate_rt", "ort_library", "runtime_environment"]

BUILD_HINT = "build it with `cargo build --release -p mate-cli` in the repository, or set MATE_RT to its path"


def find_mate_rt(explicit: str | os.PathLike[str] | None = None) -> Path:
    """The ``mate-rt`` binary: ``explicit``, else ``$MATE_RT``, else ``target/release/mate-rt``
    then ``target/debug/mate-rt`` (of ``$CARGO_TARGET_DIR``, the repository, the working
    directory), else ``mate-rt`` on ``PATH``; an :class:`ExportError` saying how to build it."""
    if explicit is not None:
        p = Path(explicit)
        if not p.is_file():
            hint = repo_hint(p) or f"; {BUILD_HINT}"
            raise ExportError(f"mate-rt binary {shown_path(p)} does not exist{hint}")
        return p
    if os.environ.get("MATE_RT"):
        return find_mate_rt(os.environ["MATE_RT"])
    targets = [Path(os.environ["CARGO_TARGET_DIR"])] if os.environ.get("CARGO_TARGET_DIR") else []
    targets += [REPO_ROOT / "target", Path.cwd() / "target"]
    looked = []
    for target in targets:
        for profile in ("release", "debug"):
            p = target / profile / "mate-rt"
            looked.append(str(p))
            if p.is_file():
                return p
    on_path = shutil.which("mate-rt")
    if on_path:
        return Path(on_path)
    raise ExportError(f"the mate-rt binary is not built (looked for {', '.join(dict.fromkeys(looked))} and on PATH); {BUILD_HINT}")


def ort_library() -> Path | None:
    """The ``libonnxruntime.so`` of the installed ``onnxruntime`` wheel (the ``export`` extra),
    found without importing it; None when the wheel is not installed."""
    spec = importlib.util.find_spec("onnxruntime")
    if spec is None or spec.origin is None:
        return None
    found = sorted((Path(spec.origin).parent / "capi").glob("libonnxruntime.so*"))
    return found[0] if found else None


def runtime_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """``base`` (default ``os.environ``) with ``ORT_DYLIB_PATH`` set to :func:`ort_library` when
    it is unset and the wheel is installed (a set one is kept: the user's choice)."""
    env = dict(os.environ if base is None else base)
    if not env.get("ORT_DYLIB_PATH"):
        lib = ort_library()
        if lib is not None:
            env["ORT_DYLIB_PATH"] = str(lib)
    return env
