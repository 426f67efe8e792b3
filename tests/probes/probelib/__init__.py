"""The categories of the reliability probes (tests/probes/README.md): name -> case factory."""

from __future__ import annotations

import random
from collections.abc import Callable

from probelib.core import Case, Work


def _lazy(module: str) -> Callable[[Work, random.Random], list[Case]]:
    def make(work: Work, rng: random.Random) -> list[Case]:
        import importlib

        return importlib.import_module(f"probelib.{module}").cases(work, rng)

    return make


CATEGORIES: dict[str, Callable[[Work, random.Random], list[Case]]] = {
    "train-interrupt": _lazy("cat_train"),
    "grid-interrupt": _lazy("cat_grid"),
    "checkpoint": _lazy("cat_checkpoint"),
    "cli": _lazy("cat_cli"),
    "bundle": _lazy("cat_bundle"),
    "python-api": _lazy("cat_pyapi"),
    "resources": _lazy("cat_resources"),
}
