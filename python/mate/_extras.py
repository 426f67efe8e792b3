"""The optional dependency groups (extras) and the error that names the one to install.

A leaf module: anything may import it (the CLI before a command starts, the statistics and the
grid's Ray backend when they import scipy or ray) without importing any optional dependency.
"""

from __future__ import annotations

import importlib.util

from mate.errors import MissingExtraError

__all__ = ["EXTRA_MODULES", "extra_of", "installed", "missing_extra"]

EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "train": ("torch", "safetensors", "tensorboard", "tqdm"),
    "export": ("torch", "safetensors", "onnx", "onnxruntime"),
    "analysis": ("scipy", "matplotlib", "sklearn", "PIL", "pyarrow", "ray"),
    "interop": ("torch", "gymnasium", "torchrl", "tensordict", "stable_baselines3", "ray"),
    "render": ("pygame",),
}
"""The import names behind each extra of pyproject.toml (tests/python/test_packaging.py checks
that the two agree)."""


def missing_extra(module: str, extra: str, command: str | None = None) -> MissingExtraError:
    """The error for a missing optional dependency: names the extra to install."""
    who = f"`mate {command}` needs" if command else "this needs"
    return MissingExtraError(
        f"{who} the '{extra}' extra ({module} is not installed): pip install 'mate-rl[{extra}]' "
        f"(in a source checkout: pip install -r requirements/{extra}.txt)",
        extra=extra,
        module=module,
    )


def installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ValueError, ImportError):  # sys.modules[module] is None: blocked on purpose
        return False


def extra_of(module: str | None) -> str | None:
    top = (module or "").split(".", 1)[0]
    for extra, modules in EXTRA_MODULES.items():
        if top in modules:
            return extra
    return None
