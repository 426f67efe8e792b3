"""Writing figures: one writer for every PNG and PDF of `mate report`, `tsne`, `mixing` and
`analyse`, atomic (a reader sees the old figure or the new one) and byte-stable (a rebuilt figure
equals the committed one: a PDF carries no creation date).

Outputs are regular files only: a path that is a symbolic link (dangling or not), a FIFO, a
device or a folder is refused with a `MateIOError`, never written through or replaced. The
commands check all their output paths with :func:`check_outputs` before any work, so a refused
path writes nothing (not the PNG of a figure whose PDF is refused), and :func:`save_figure`
checks again before rendering and once more just before the rename
(:func:`mate.files.atomic_write_bytes`)."""

from __future__ import annotations

import io
import os
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mate.errors import MateIOError
from mate.files import atomic_write_bytes

__all__ = ["check_output_folder", "check_outputs", "save_figure", "save_figures", "stable_figure_metadata"]


def stable_figure_metadata(fmt: str) -> dict[str, Any]:
    """Figure metadata that keeps a rebuilt figure byte-identical: a PDF carries no creation date."""
    return {"CreationDate": None} if fmt == "pdf" else {}


def check_outputs(paths: Iterable[str | os.PathLike[str]]) -> None:
    """Refuse, with a `MateIOError` naming the first such path, output paths that exist and are
    not regular files (a symbolic link, even to a regular file, a FIFO, a device, a folder).
    Absent paths and regular files pass: those the atomic writers create or replace."""
    for p in paths:
        path = Path(p)
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            continue
        except NotADirectoryError:
            continue  # a file in the path: the folder check (or the write) says so
        except OSError as err:
            raise MateIOError(f"cannot check the output {path}: {err.strerror or err}") from None
        if not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "a symbolic link" if stat.S_ISLNK(st.st_mode) else "not a regular file"
            raise MateIOError(f"refusing to replace {path}: it is {kind}; choose a path to a regular file")


def check_output_folder(folder: str | os.PathLike[str], error: type[Exception] = MateIOError, what: str = "output folder") -> Path:
    """`folder` as a Path if it is a folder or can be created as one (nothing is created);
    else `error` saying which part of the path is in the way."""
    folder = Path(folder)
    probe = folder
    while not os.path.lexists(probe) and probe.parent != probe:
        probe = probe.parent
    if os.path.lexists(probe) and not probe.is_dir():
        where = "" if probe == folder else f" ({probe} is a file)"
        raise error(f"{what} {folder} is not a folder{where}; choose a folder path")
    return folder


def save_figure(fig: Any, path: str | Path, *, dpi: float | None = None, **savefig: Any) -> Path:
    """Render `fig` in the format of `path`'s suffix and write it atomically (regular files only:
    the path is checked before rendering and again before the rename)."""
    path = Path(path)
    check_outputs([path])
    fmt = path.suffix[1:]
    data = io.BytesIO()
    fig.savefig(data, format=fmt, dpi=dpi, metadata=stable_figure_metadata(fmt), **savefig)
    atomic_write_bytes(path, data.getbuffer())
    return path


def save_figures(fig: Any, paths: Iterable[str | Path], *, dpi: float | None = None, **savefig: Any) -> list[Path]:
    """:func:`save_figure` of one figure into several files (its PNG and PDF), all paths checked
    before the first is written."""
    out = [Path(p) for p in paths]
    check_outputs(out)
    return [save_figure(fig, p, dpi=dpi, **savefig) for p in out]
