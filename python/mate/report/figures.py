"""Writing figures: one writer for every PNG and PDF of `mate report`, `tsne`, `mixing` and
`analyse`, atomic (a reader sees the old figure or the new one) and byte-stable (a rebuilt figure
equals the committed one: a PDF carries no creation date)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from mate.files import atomic_write_bytes

__all__ = ["save_figure", "stable_figure_metadata"]


def stable_figure_metadata(fmt: str) -> dict[str, Any]:
    """Figure metadata that keeps a rebuilt figure byte-identical: a PDF carries no creation date."""
    return {"CreationDate": None} if fmt == "pdf" else {}


def save_figure(fig: Any, path: str | Path, *, dpi: float | None = None, **savefig: Any) -> Path:
    """Render `fig` in the format of `path`'s suffix and write it atomically (regular files only)."""
    path = Path(path)
    fmt = path.suffix[1:]
    data = io.BytesIO()
    fig.savefig(data, format=fmt, dpi=dpi, metadata=stable_figure_metadata(fmt), **savefig)
    atomic_write_bytes(path, data.getbuffer())
    return path
