"""Analysis of learned task embeddings: the paper's t-SNE figure and Mix-MATE mixing-weight figure.

Input is what ``mate-rt embed BUNDLE --out FILE`` writes: one row per (episode, step, agent) with
the columns ``episode, step, agent, variant, action, mu_0.., logvar_0..`` and, for Mix-MATE
teams, ``mixing_weight`` (CSV; JSONL with ``mu`` / ``logvar`` lists; or Parquet with the CSV's
columns, read with pyarrow). Row ``(e, t, i)`` holds
the embedding agent ``i`` acted on at step ``t`` of the first episode of env ``e``.

* :func:`load_embeddings` reads and validates such a file (:class:`EmbeddingData`).
* :func:`tsne_figure` projects the embeddings with t-SNE, colours by variant (layout) and makes
  later time steps more opaque (Figure "mate_tsne").
* :func:`mixing_figure` plots each agent's mixing weight over one episode above frames of that
  episode at evenly spaced steps.
* :func:`analyse_bundle` runs ``mate-rt embed`` (and ``mate-rt render`` for Mix-MATE teams) and
  writes both figures.

Which episode the frames show. ``mate-rt embed --seed S`` runs env ``e`` on generator stream
``e`` of ``S`` (``Rng::for_stream``, ``rust/mate-cli/src/play.rs``), while ``mate-rt render
--seed S`` and ``mate.envs.make(task, seed=S)`` seed a single env with ``Rng::new(S)``: with the
same number they play *different* episodes. :func:`render_seed` computes the single-env seed of
stream ``e`` (``Rng::for_stream(S, e) == Rng::new(render_seed(S, e))``), so ``mate-rt render
--greedy --seed render_seed(S, e)`` shows episode ``e`` of ``mate-rt embed --greedy --seed S``.
Frames are checked, not trusted: a GIF must have one frame per step plus the final state and
match, pixel for pixel, a Python replay of the recorded ``action`` column on
``mate.envs.make(task, seed=render_seed(S, e))``; the replay must draw the recorded variant and
end exactly at the recorded last step. Without a GIF the replay's own frames are used (the file
holds no observations, so a replay is checked only by its variant and where the episode ends; an
episode truncated at the step limit under a wrong seed would go unnoticed: pass the right seed).

Figures are drawn on Matplotlib's Agg canvas directly (no pyplot, no global backend change).
Errors are :class:`mate.errors.AnalysisError`.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mate.errors import AnalysisError, MateError, MateIOError
from mate.export.runtime import find_mate_rt, runtime_environment
from mate.files import MAX_TABLE_BYTES, missing_folders, open_capped, remove_empty_folders, repo_hint, shown_path
from mate.report.figures import check_output_folder, check_outputs, save_figure

__all__ = [
    "REQUIRED_COLUMNS",
    "EmbeddingData",
    "TsneResult",
    "MixingResult",
    "BundleAnalysis",
    "load_embeddings",
    "render_seed",
    "replay_frames",
    "read_gif_frames",
    "check_frames",
    "step_alpha",
    "tsne_figure",
    "mixing_figure",
    "find_mate_rt",
    "analyse_bundle",
]

REQUIRED_COLUMNS = ("episode", "step", "agent", "variant", "action")
"""Integer columns every embedding file has, before ``mu_*`` and ``logvar_*``."""

_MASK64 = (1 << 64) - 1


# ----------------------------------------------------------------------------------------------
# loading


@dataclass
class EmbeddingData:
    """The rows of one embedding file, as arrays (``R`` rows, latent size ``L``)."""

    path: Path
    episode: np.ndarray
    """Env / episode index of each row  # (R,) int64."""
    step: np.ndarray
    """Step inside the episode  # (R,) int64."""
    agent: np.ndarray
    """Agent index  # (R,) int64."""
    variant: np.ndarray
    """Variant (layout) index of the episode  # (R,) int64."""
    action: np.ndarray
    """Action the agent took at that step  # (R,) int64."""
    mu: np.ndarray
    """Posterior means  # (R, L) float64."""
    logvar: np.ndarray
    """Posterior log-variances  # (R, L) float64."""
    mixing_weight: np.ndarray | None = None
    """Mix-MATE mixing weight of the agent's embedding  # (R,), or None for other teams."""

    @property
    def n_rows(self) -> int:
        return int(self.episode.shape[0])

    @property
    def latent_dim(self) -> int:
        return int(self.mu.shape[1])

    @property
    def n_agents(self) -> int:
        return int(self.agent.max()) + 1

    @property
    def episodes(self) -> list[int]:
        """The episode indices present, ascending."""
        return sorted({int(e) for e in self.episode})

    def features(self, mu_only: bool = False) -> np.ndarray:
        """``[mu, logvar]`` per row (or ``mu`` alone)  # (R, L) or (R, 2L)."""
        return self.mu if mu_only else np.concatenate([self.mu, self.logvar], axis=1)

    def episode_table(self, episode: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """One episode as ``(steps (T,), actions (T, N), weights (T, N) or empty, variant)``.

        Checks that the episode is present and has every agent at every step 0..T-1.
        """
        rows = np.flatnonzero(self.episode == episode)
        if rows.size == 0:
            raise AnalysisError(f"{self.path}: episode {episode} is not in the file (episodes present: {_short_list(self.episodes)})")
        n = self.n_agents
        steps = self.step[rows]
        t_len = int(steps.max()) + 1
        filled = np.zeros((t_len, n), dtype=bool)
        actions = np.zeros((t_len, n), dtype=np.int64)
        weights = np.zeros((t_len, n)) if self.mixing_weight is not None else np.zeros((0, n))
        for r in rows:
            t, a = int(self.step[r]), int(self.agent[r])
            if filled[t, a]:
                raise AnalysisError(f"{self.path}: episode {episode} has two rows for step {t}, agent {a}")
            filled[t, a] = True
            actions[t, a] = self.action[r]
            if self.mixing_weight is not None:
                weights[t, a] = self.mixing_weight[r]
        if not filled.all():
            t, a = np.argwhere(~filled)[0]
            raise AnalysisError(
                f"{self.path}: episode {episode} has no row for step {t}, agent {a} (steps must run 0..{t_len - 1} for every agent)"
            )
        variants = np.unique(self.variant[rows])
        if variants.size != 1:
            raise AnalysisError(f"{self.path}: episode {episode} has rows of several variants {variants.tolist()}")
        return np.arange(t_len), actions, weights, int(variants[0])


def _short_list(xs: Sequence[Any], limit: int = 12) -> str:
    shown = ", ".join(str(x) for x in xs[:limit])
    return shown + (", ..." if len(xs) > limit else "")


def _numbered_columns(path: Path, header: Sequence[str], prefix: str) -> list[str]:
    cols = [c for c in header if c.startswith(prefix) and c[len(prefix) :].isdigit()]
    expected = [f"{prefix}{j}" for j in range(len(cols))]
    if sorted(cols, key=lambda c: int(c[len(prefix) :])) != expected:
        raise AnalysisError(
            f"embedding file {path}: columns {prefix}* must be numbered {prefix}0..{prefix}{len(cols) - 1} without gaps, got {cols}"
        )
    return expected


def _open_table(path: Path) -> io.TextIOWrapper:
    """An embedding file opened for reading, once it is a regular file under MAX_TABLE_BYTES
    (a 2 GB sparse file was read whole, then a MemoryError traceback)."""
    try:
        return open_capped(path, MAX_TABLE_BYTES, "embedding file")
    except MateIOError as err:
        raise AnalysisError(str(err)) from None


def _load_csv(path: Path) -> dict[str, Any]:
    with _open_table(path) as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or not any(h.strip() for h in header):
            raise AnalysisError(f"embedding file {path} is empty (no header line); write it with `mate-rt embed BUNDLE --out {path}`")
        header = [h.strip() for h in header]
        mu_cols = _numbered_columns(path, header, "mu_")
        lv_cols = _numbered_columns(path, header, "logvar_")
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if not mu_cols:
            missing.append("mu_0..")
        if not lv_cols:
            missing.append("logvar_0..")
        if missing:
            raise AnalysisError(
                f"embedding file {path} lacks the column(s) {', '.join(missing)}; expected {', '.join(REQUIRED_COLUMNS)}, "
                f"mu_0.., logvar_0.. [, mixing_weight] as written by `mate-rt embed` (header was: {','.join(header)})"
            )
        if len(mu_cols) != len(lv_cols):
            raise AnalysisError(f"embedding file {path} has {len(mu_cols)} mu_* but {len(lv_cols)} logvar_* columns")
        index = {c: i for i, c in enumerate(header)}
        ints: list[list[int]] = []
        floats: list[list[float]] = []
        weights: list[float] = []
        has_w = "mixing_weight" in index
        for line_no, row in enumerate(reader, start=2):
            if not row or (len(row) == 1 and not row[0].strip()):
                continue
            if len(row) != len(header):
                raise AnalysisError(f"{path}, line {line_no}: {len(row)} fields, expected {len(header)}")
            try:
                ints.append([int(row[index[c]]) for c in REQUIRED_COLUMNS])
                floats.append([float(row[index[c]]) for c in mu_cols + lv_cols])
                if has_w:
                    weights.append(float(row[index["mixing_weight"]]))
            except ValueError as err:
                raise AnalysisError(f"{path}, line {line_no}: not a number ({err})") from None
    return {"ints": ints, "floats": floats, "weights": weights if has_w else None, "latent": len(mu_cols)}


def _load_jsonl(path: Path) -> dict[str, Any]:
    ints: list[list[int]] = []
    floats: list[list[float]] = []
    weights: list[float] = []
    has_w: bool | None = None
    latent: int | None = None
    with _open_table(path) as f:
        for line_no, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as err:
                raise AnalysisError(f"{path}, line {line_no}: not JSON ({err})") from None
            if not isinstance(rec, dict):
                raise AnalysisError(f"{path}, line {line_no}: expected a JSON object per line")
            missing = [k for k in (*REQUIRED_COLUMNS, "mu", "logvar") if k not in rec]
            if missing:
                raise AnalysisError(
                    f"{path}, line {line_no}: record lacks the key(s) {', '.join(missing)} (as written by `mate-rt embed --format jsonl`)"
                )
            try:
                mu = [float(x) for x in rec["mu"]]
                lv = [float(x) for x in rec["logvar"]]
                ints.append([int(rec[k]) for k in REQUIRED_COLUMNS])
            except (TypeError, ValueError) as err:
                raise AnalysisError(f"{path}, line {line_no}: not a number ({err})") from None
            if latent is None:
                latent = len(mu)
            if len(mu) != latent or len(lv) != latent or latent == 0:
                raise AnalysisError(f"{path}, line {line_no}: mu and logvar must both have {latent} entries, got {len(mu)} and {len(lv)}")
            row_w = "mixing_weight" in rec
            if has_w is None:
                has_w = row_w
            if row_w != has_w:
                raise AnalysisError(f"{path}, line {line_no}: mixing_weight present in some records but not others")
            if row_w:
                weights.append(float(rec["mixing_weight"]))
            floats.append(mu + lv)
    if not ints:
        raise AnalysisError(f"embedding file {path} is empty (no records); write it with `mate-rt embed BUNDLE --out {path}`")
    return {"ints": ints, "floats": floats, "weights": weights if has_w else None, "latent": latent}


def _load_parquet(path: Path) -> dict[str, Any]:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise AnalysisError(
            f"reading the Parquet file {path} needs pyarrow: pip install -r requirements/analysis.txt (or write CSV/JSONL with mate-rt embed)"
        ) from None
    try:
        table = pq.read_table(path)
    except Exception as err:  # pyarrow raises its own ArrowInvalid / OSError subclasses
        raise AnalysisError(f"embedding file {path} is not a readable Parquet file ({err})") from None
    header = list(table.column_names)
    mu_cols = _numbered_columns(path, header, "mu_")
    lv_cols = _numbered_columns(path, header, "logvar_")
    missing = (
        [c for c in REQUIRED_COLUMNS if c not in header] + (["mu_0.."] if not mu_cols else []) + (["logvar_0.."] if not lv_cols else [])
    )
    if missing:
        raise AnalysisError(
            f"embedding file {path} lacks the column(s) {', '.join(missing)}; expected {', '.join(REQUIRED_COLUMNS)}, "
            f"mu_0.., logvar_0.. [, mixing_weight] as written by `mate-rt embed --format parquet` (columns: {', '.join(header)})"
        )
    if len(mu_cols) != len(lv_cols):
        raise AnalysisError(f"embedding file {path} has {len(mu_cols)} mu_* but {len(lv_cols)} logvar_* columns")

    def column(name: str, kind: str) -> np.ndarray:
        col = table.column(name)
        if col.null_count:
            raise AnalysisError(f"embedding file {path}: column {name} has {col.null_count} missing values")
        values = col.to_numpy()
        if values.dtype.kind not in kind:
            raise AnalysisError(
                f"embedding file {path}: column {name} has type {col.type}, expected {'integers' if kind == 'iu' else 'numbers'}"
            )
        return values

    n = table.num_rows
    ints = np.column_stack([column(c, "iu").astype(np.int64) for c in REQUIRED_COLUMNS]) if n else np.zeros((0, 5), np.int64)
    floats = np.column_stack([column(c, "iuf").astype(np.float64) for c in mu_cols + lv_cols]) if n else np.zeros((0, 2 * len(mu_cols)))
    weights = column("mixing_weight", "iuf").astype(np.float64) if "mixing_weight" in header else None
    return {"ints": ints, "floats": floats, "weights": weights, "latent": len(mu_cols)}


EMBEDDING_FORMATS = {".csv": "csv", ".jsonl": "jsonl", ".ndjson": "jsonl", ".parquet": "parquet", ".pq": "parquet"}
"""File extensions of the embedding formats (what `mate-rt embed` picks its format by)."""


def _detect_format(path: Path) -> str:
    """The format of an embedding file from its extension, or for another extension from its
    first bytes (`mate-rt embed --format F --out x.out`): Parquet's magic, a JSON object, or the
    CSV header line. Anything else is a clear error, not a decoding error deep inside a reader."""
    fmt = EMBEDDING_FORMATS.get(path.suffix.lower())
    if fmt is not None:
        return fmt
    with path.open("rb") as f:
        head = f.read(64)
    if head.startswith(b"PAR1"):
        return "parquet"
    if head.lstrip().startswith(b"{"):
        return "jsonl"
    if head.startswith(b"episode,"):
        return "csv"
    known = ", ".join(EMBEDDING_FORMATS)
    raise AnalysisError(
        f"embedding file {path}: unknown extension {path.suffix or '(none)'!r} and contents that are not CSV, JSONL or Parquet; "
        f"expected a file written by `mate-rt embed` ({known})"
    )


def load_embeddings(path: str | os.PathLike[str], fmt: str | None = None) -> EmbeddingData:
    """Read and validate a file written by ``mate-rt embed`` (``fmt``: "csv", "jsonl" or
    "parquet"; by default from the extension, as mate-rt picks it, or else from the contents)."""
    path = Path(path)
    if not path.is_file():
        if path.is_dir():
            raise AnalysisError(
                f"embedding file {shown_path(path)} is a folder, not a file; write one with `mate-rt embed BUNDLE --out FILE`"
            )
        hint = repo_hint(path) or f"; write one with `mate-rt embed BUNDLE --out {path}`"
        raise AnalysisError(f"embedding file {shown_path(path)} does not exist{hint}")
    if fmt is not None and fmt not in ("csv", "jsonl", "parquet"):
        raise AnalysisError(f"unknown embedding format {fmt!r}: use 'csv', 'jsonl' or 'parquet'")
    if path.stat().st_size == 0:
        raise AnalysisError(f"embedding file {path} is empty (0 bytes); write it with `mate-rt embed BUNDLE --out {path}`")
    fmt = fmt or _detect_format(path)
    loaders = {"csv": _load_csv, "jsonl": _load_jsonl, "parquet": _load_parquet}
    try:
        raw = loaders[fmt](path)
    except UnicodeDecodeError as err:
        raise AnalysisError(
            f"embedding file {path} is not {fmt.upper()} text (byte {err.start} is not UTF-8); is it a Parquet file?"
        ) from None
    if len(raw["ints"]) == 0:
        raise AnalysisError(f"embedding file {path} has a header but no rows")
    ints = np.asarray(raw["ints"], dtype=np.int64)
    floats = np.asarray(raw["floats"], dtype=np.float64)
    if (ints < 0).any():
        col = REQUIRED_COLUMNS[int(np.argwhere(ints < 0)[0, 1])]
        raise AnalysisError(f"embedding file {path}: column {col} has negative values")
    if not np.isfinite(floats).all():
        raise AnalysisError(f"embedding file {path}: mu/logvar contain NaN or infinite values")
    latent = int(raw["latent"])
    weights = None if raw["weights"] is None else np.asarray(raw["weights"], dtype=np.float64)
    return EmbeddingData(
        path=path,
        episode=ints[:, 0],
        step=ints[:, 1],
        agent=ints[:, 2],
        variant=ints[:, 3],
        action=ints[:, 4],
        mu=floats[:, :latent],
        logvar=floats[:, latent:],
        mixing_weight=weights,
    )


def _as_data(data: EmbeddingData | str | os.PathLike[str]) -> EmbeddingData:
    return data if isinstance(data, EmbeddingData) else load_embeddings(data)


def _task_info(task: str) -> Any:
    from mate import envs

    try:
        return envs.task_info(task)
    except MateError as err:  # unknown task: keep its message (it lists the valid ids)
        raise AnalysisError(f"task {task!r}: {err}") from None


def _check_fits(data: EmbeddingData, task: str) -> Any:
    info = _task_info(task)
    if data.n_agents > info.n_agents:
        raise AnalysisError(
            f"{data.path} has agents 0..{data.n_agents - 1} but task {task} has {info.n_agents}; was it written for another task?"
        )
    bad = int(data.variant.max())
    if bad >= info.n_variants:
        raise AnalysisError(
            f"{data.path} has variant {bad} but task {task} has variants 0..{info.n_variants - 1}; was it written for another task?"
        )
    return info


# ----------------------------------------------------------------------------------------------
# frames of one episode


def render_seed(seed: int, episode: int) -> int:
    """The single-env seed of vector-env stream ``episode`` of ``seed``.

    Mirrors ``Rng::for_stream`` (``rust/mate-envs/src/rng.rs``): ``mate-rt embed --seed seed``
    runs env ``e`` on ``Rng::for_stream(seed, e) == Rng::new(render_seed(seed, e))``, and
    ``mate-rt render --seed X`` / ``mate.envs.make(task, seed=X)`` use ``Rng::new(X)``.
    """
    x = (seed ^ ((episode * 0xD1B5_4A32_D192_ED03) & _MASK64)) & _MASK64
    x = (x + 0x9E37_79B9_7F4A_7C15) & _MASK64  # one SplitMix64 step
    z = x
    z = ((z ^ (z >> 30)) * 0xBF58_476D_1CE4_E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D0_49BB_1331_11EB) & _MASK64
    return z ^ (z >> 31)


def replay_frames(task: str, seed: int, episode: int, actions: np.ndarray, variant: int | None = None) -> list[np.ndarray]:
    """Frames of episode ``episode`` of ``mate-rt embed --seed seed``, replayed in Python.

    Steps ``mate.envs.make(task, seed=render_seed(seed, episode), render_mode="rgb_array")``
    with the recorded ``actions`` (T, N) and returns the T + 1 frames (initial state, then the
    state after every step). Raises :class:`AnalysisError` if the replay draws another variant
    or does not end exactly after step T - 1, i.e. it is not the recorded episode.
    """
    from mate import envs

    env = envs.make(task, seed=render_seed(seed, episode), render_mode="rgb_array")
    try:
        _, infos = env.reset()
        drawn = int(infos[env.possible_agents[0]]["variant"])
        hint = f"was --seed {seed} the seed given to `mate-rt embed`?"
        if variant is not None and drawn != variant:
            raise AnalysisError(f"replay of episode {episode} drew variant {drawn}, the file says {variant}; {hint}")
        frames = [np.asarray(env.render())]
        n_steps = actions.shape[0]
        for t in range(n_steps):
            if not env.agents:
                raise AnalysisError(f"replay of episode {episode} ended after {t} steps, the file has {n_steps}; {hint}")
            env.step({a: int(actions[t, i]) for i, a in enumerate(env.possible_agents)})
            frames.append(np.asarray(env.render()))
        if env.agents:
            raise AnalysisError(f"replay of episode {episode} did not end after the file's {n_steps} steps; {hint}")
    finally:
        env.close()
    return frames


def read_gif_frames(path: str | os.PathLike[str]) -> list[np.ndarray]:
    """Every frame of a GIF as an RGB array (H, W, 3) uint8."""
    from PIL import Image, ImageSequence, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        hint = repo_hint(path) or f"; write it with `mate-rt render --bundle BUNDLE --greedy --out {path}`"
        raise AnalysisError(f"frames file {shown_path(path)} does not exist{hint}")
    try:
        with Image.open(path) as im:
            return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
    except (UnidentifiedImageError, OSError) as err:
        raise AnalysisError(f"frames file {path} is not a readable image: {err}") from None


def check_frames(frames: Sequence[np.ndarray], reference: Sequence[np.ndarray], tolerance: int = 8) -> str | None:
    """Why ``frames`` are not the episode of ``reference`` (None when they are): same count and
    size, and every pixel within ``tolerance`` (GIF palettes may round colours)."""
    if len(frames) != len(reference):
        return f"{len(frames)} frames (= {len(frames) - 1} steps) but the episode has {len(reference)} ({len(reference) - 1} steps)"
    for t, (a, b) in enumerate(zip(frames, reference, strict=True)):
        if a.shape != b.shape:
            return f"frame {t} is {a.shape[1]}x{a.shape[0]} but the env renders {b.shape[1]}x{b.shape[0]}"
        diff = int(np.abs(a.astype(np.int16) - b.astype(np.int16)).max())
        if diff > tolerance:
            return f"frame {t} differs from the replayed episode (max pixel difference {diff})"
    return None


# ----------------------------------------------------------------------------------------------
# figures


def _check_outputs(out_dir: str | os.PathLike[str], files: Sequence[str]) -> list[Path]:
    """The paths of `files` in `out_dir`, after checking, before any work, that `out_dir` is (or
    can become) a folder and that none of them is a link or other non-regular file."""
    out = check_output_folder(out_dir, AnalysisError)
    paths = [out / f for f in files]
    try:
        check_outputs(paths)
    except MateIOError as err:
        raise AnalysisError(str(err)) from None
    return paths


def _figure_paths(out_dir: str | os.PathLike[str], name: str) -> tuple[Path, Path]:
    """`out_dir/NAME.png` and `.pdf`, checked (see `_check_outputs`); `name` must be a plain file
    name, so a figure cannot land outside `out_dir`."""
    if name in ("", ".", "..") or any(sep in name for sep in ("/", "\\", "\x00")):
        raise AnalysisError(
            f"figure name {name!r} must be a plain file name (no folder part, not empty, not '.' or '..'): "
            "the figure is written into the output folder as NAME.png and NAME.pdf"
        )
    png, pdf = _check_outputs(out_dir, [f"{name}.png", f"{name}.pdf"])
    return png, pdf


def _save(fig: Any, png: Path, pdf: Path) -> tuple[Path, Path]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    created = missing_folders(png.parent)
    wrote_png = False
    try:
        png.parent.mkdir(parents=True, exist_ok=True)
        check_outputs([png, pdf])  # again, both before either is written: the work took a while
        save_figure(fig, png, dpi=150, bbox_inches="tight")
        wrote_png = True
        save_figure(fig, pdf, bbox_inches="tight")
    except OSError as err:
        # neither file, nor a folder this made (a full disk left an empty folder, or a PNG without its PDF)
        if wrote_png:
            with contextlib.suppress(OSError):
                png.unlink()
        remove_empty_folders(created)
        raise AnalysisError(f"cannot write the figure into {png.parent}: {err}") from None
    return png, pdf


def _colours(n: int) -> np.ndarray:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return np.array([cmap(i % cmap.N) for i in range(n)])


@dataclass
class TsneResult:
    """The t-SNE projection and where the figure went (``P`` points)."""

    coords: np.ndarray
    """2-D t-SNE coordinates  # (P, 2)."""
    labels: np.ndarray
    """Index into ``label_names`` of each point (its variant / layout)  # (P,)."""
    label_names: list[str]
    steps: np.ndarray
    """Time step of each point  # (P,)."""
    alpha: np.ndarray
    """Opacity of each point, rising with the step  # (P,)."""
    episode: np.ndarray
    """Episode of each point  # (P,)."""
    agent: np.ndarray
    """Agent of each point, -1 for agent-averaged points  # (P,)."""
    source: np.ndarray
    """Which input file each point came from  # (P,)."""
    perplexity: float
    png: Path
    pdf: Path


def step_alpha(steps: np.ndarray, alpha_min: float = 0.15) -> np.ndarray:
    """Opacity per point: ``alpha_min`` at step 0 rising linearly to 1 at the last step seen."""
    top = max(int(np.max(steps)), 1) if len(steps) else 1
    return alpha_min + (1.0 - alpha_min) * np.asarray(steps, dtype=np.float64) / top


def tsne_figure(
    data: EmbeddingData | str | os.PathLike[str] | Sequence[EmbeddingData | str | os.PathLike[str]],
    task: str | Sequence[str],
    out_dir: str | os.PathLike[str],
    *,
    mu_only: bool = False,
    per: str = "row",
    max_points: int = 5000,
    perplexity: float = 30.0,
    seed: int = 0,
    alpha_min: float = 0.15,
    name: str = "tsne",
    title: str | None = None,
) -> TsneResult:
    """t-SNE of task embeddings, coloured by variant (layout), later steps more opaque.

    ``data``: one embedding file (or :class:`EmbeddingData`) or several, with ``task`` the task
    of each (one task id applies to all). ``per="row"``: one point per (episode, step, agent);
    ``per="step"``: one point per (episode, step), the agents' embeddings averaged. Features are
    ``[mu, logvar]`` (``mu_only``: ``mu``). At most ``max_points`` points are kept (a seeded
    uniform subsample); perplexity is clipped to ``(points - 1) / 3`` (at least 1). The t-SNE
    uses ``random_state=seed mod 2**32``, so the same inputs give the same coordinates. Writes
    ``out_dir/NAME.png`` and ``.pdf``.
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from sklearn.manifold import TSNE

    png, pdf = _figure_paths(out_dir, name)
    sources = list(data) if isinstance(data, list | tuple) else [data]
    if not sources:
        raise AnalysisError("tsne_figure needs at least one embedding file")
    tasks = [task] * len(sources) if isinstance(task, str) else list(task)
    if len(tasks) == 1 and len(sources) > 1:
        tasks = tasks * len(sources)
    if len(tasks) != len(sources):
        raise AnalysisError(f"{len(sources)} embedding files but {len(tasks)} task ids: give one task, or one per file")
    if per not in ("row", "step"):
        raise AnalysisError(f"per must be 'row' or 'step', got {per!r}")
    if max_points < 3:
        raise AnalysisError(f"max_points must be at least 3, got {max_points}")

    label_names: list[str] = []
    label_of: dict[tuple[str, int], int] = {}
    feats, labels, steps, eps, agents, src = [], [], [], [], [], []
    dims = set()
    for k, (source, task_id) in enumerate(zip(sources, tasks, strict=True)):
        d = _as_data(source)
        info = _check_fits(d, task_id)
        x = d.features(mu_only)
        dims.add(x.shape[1])
        if len(dims) > 1:
            raise AnalysisError(
                f"{d.path} has embeddings of size {x.shape[1]}, the other files {sorted(dims - {x.shape[1]})}; project one team's embeddings at a time"
            )
        if per == "step":
            keys = np.stack([d.episode, d.step], axis=1)
            uniq, inv = np.unique(keys, axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            sums = np.zeros((len(uniq), x.shape[1]))
            np.add.at(sums, inv, x)
            x = sums / np.bincount(inv, minlength=len(uniq))[:, None]
            variant = np.zeros(len(uniq), dtype=np.int64)
            variant[inv] = d.variant
            ep, st, ag = uniq[:, 0], uniq[:, 1], np.full(len(uniq), -1)
        else:
            variant, ep, st, ag = d.variant, d.episode, d.step, d.agent
        for v in np.unique(variant):
            key = (task_id, int(v))
            if key not in label_of:
                vname = info.variants[int(v)]
                multi = len(set(tasks)) > 1
                label_of[key] = len(label_names)
                label_names.append((task_id if info.n_variants == 1 else f"{task_id}: {vname}") if multi else vname)
        feats.append(x)
        labels.append(np.array([label_of[(task_id, int(v))] for v in variant], dtype=np.int64))
        steps.append(np.asarray(st))
        eps.append(np.asarray(ep))
        agents.append(np.asarray(ag))
        src.append(np.full(len(x), k))

    X = np.concatenate(feats)
    lab, stp, epi, agt, srcs = (np.concatenate(a) for a in (labels, steps, eps, agents, src))
    n = len(X)
    if n > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(n, size=max_points, replace=False))
        X, lab, stp, epi, agt, srcs = X[keep], lab[keep], stp[keep], epi[keep], agt[keep], srcs[keep]
        n = max_points
    if n < 3:
        raise AnalysisError(f"t-SNE needs at least 3 points, the input has {n}; embed more episodes")
    perp = float(min(perplexity, max(1.0, (n - 1) / 3.0)))
    # scikit-learn takes seeds below 2^32 only; mate's seeds go to 2^63 - 1 (a bare
    # InvalidParameterError traceback): the same seed mod 2^32 for both commands
    state = seed % (1 << 32)
    coords = TSNE(n_components=2, perplexity=perp, init="pca", random_state=state, learning_rate="auto").fit_transform(X)
    alpha = step_alpha(stp, alpha_min)

    colours = _colours(len(label_names))
    rgba = colours[lab].copy()
    rgba[:, 3] = alpha
    order = np.argsort(stp, kind="stable")  # later (more opaque) steps drawn on top
    fig = Figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot()
    ax.scatter(coords[order, 0], coords[order, 1], c=rgba[order], s=14, linewidths=0)
    handles = [Line2D([], [], marker="o", linestyle="", color=colours[i], label=nm) for i, nm in enumerate(label_names)]
    ax.legend(handles=handles, title="variant" if len(set(tasks)) == 1 else "task", loc="best", fontsize=8, title_fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    what = "mu" if mu_only else "[mu, logvar]"
    unit = "agent-averaged steps" if per == "step" else "agent steps"
    ax.set_title(title or f"t-SNE of task embeddings {what}: {', '.join(dict.fromkeys(tasks))}", fontsize=10)
    ax.set_xlabel(f"{n} {unit}, perplexity {perp:g}; opacity = time step (later = more opaque)", fontsize=8)
    _save(fig, png, pdf)
    return TsneResult(coords, lab, label_names, stp, alpha, epi, agt, srcs, perp, png, pdf)


@dataclass
class MixingResult:
    """One episode's mixing weights and where the figure went (``T`` steps, ``N`` agents)."""

    episode: int
    variant: int
    steps: np.ndarray
    """Steps 0..T-1  # (T,)."""
    weights: np.ndarray
    """Mixing weight of each agent at each step  # (T, N)."""
    frame_steps: list[int]
    """Steps shown in the frame strip (frame t is the state the agents acted on at step t)."""
    frames_source: str
    """``"gif"`` (checked against the replay unless verify=False), ``"frames"`` or ``"python-replay"``."""
    png: Path
    pdf: Path
    notes: list[str] = field(default_factory=list)


def mixing_figure(
    data: EmbeddingData | str | os.PathLike[str],
    task: str,
    out_dir: str | os.PathLike[str],
    *,
    episode: int = 0,
    frames: str | os.PathLike[str] | Sequence[np.ndarray] | None = None,
    seed: int = 0,
    n_frames: int = 5,
    verify: bool = True,
    name: str = "mixing",
    title: str | None = None,
) -> MixingResult:
    """Mix-MATE mixing weights of every agent over one episode, above K frames of it.

    ``frames``: a GIF of the episode (e.g. ``mate-rt render --bundle B --greedy --seed
    render_seed(seed, episode)``), a sequence of RGB arrays, or None to replay the episode in
    Python from the file's ``action`` column (``seed``: the seed given to ``mate-rt embed``).
    A GIF must have T + 1 frames and, with ``verify``, equal the replay, else
    :class:`AnalysisError` says which episode it shows instead. Writes ``out_dir/NAME.png`` and
    ``.pdf``.
    """
    from matplotlib.figure import Figure

    png, pdf = _figure_paths(out_dir, name)
    d = _as_data(data)
    if d.mixing_weight is None:
        raise AnalysisError(f"{d.path} has no mixing_weight column: mixing weights exist only for Mix-MATE teams")
    _check_fits(d, task)
    if n_frames < 1:
        raise AnalysisError(f"n_frames must be at least 1, got {n_frames}")
    steps, actions, weights, variant = d.episode_table(episode)
    t_len, n_agents = weights.shape
    notes: list[str] = []

    if frames is None:
        shown = replay_frames(task, seed, episode, actions, variant)
        source = "python-replay"
        notes.append(f"frames replayed in Python: mate.envs.make({task!r}, seed={render_seed(seed, episode)}) with the recorded actions")
    elif isinstance(frames, str | os.PathLike):
        shown = read_gif_frames(frames)
        source = "gif"
        fix = (
            f"`mate-rt render --bundle BUNDLE --greedy --seed {render_seed(seed, episode)}` shows episode {episode} of "
            f"`mate-rt embed BUNDLE --greedy --seed {seed}`; or leave out the frames to replay the episode in Python"
        )
        if len(shown) != t_len + 1:
            raise AnalysisError(
                f"{frames} is not episode {episode} of {d.path}: {len(shown)} frames (= {len(shown) - 1} steps) but the episode has {t_len} steps; {fix}"
            )
        if verify:
            why = check_frames(shown, replay_frames(task, seed, episode, actions, variant))
            if why is not None:
                raise AnalysisError(f"{frames} is not episode {episode} of {d.path}: {why}; {fix}")
            notes.append(f"{frames} checked: pixel-identical to the Python replay of episode {episode}")
        else:
            notes.append(f"{frames} checked by frame count only ({t_len + 1})")
    else:
        shown = [np.asarray(f) for f in frames]
        source = "frames"
        if len(shown) != t_len + 1:
            raise AnalysisError(f"got {len(shown)} frames but episode {episode} has {t_len} steps (expected {t_len + 1} frames)")

    k = min(n_frames, t_len)
    frame_steps = sorted({int(round(x)) for x in np.linspace(0, t_len - 1, k)})

    fig = Figure(figsize=(max(6.4, 1.9 * len(frame_steps)), 5.6))
    grid = fig.add_gridspec(2, len(frame_steps), height_ratios=[1.25, 1.0], hspace=0.35)
    ax = fig.add_subplot(grid[0, :])
    colours = _colours(n_agents)
    for a in range(n_agents):
        ax.plot(steps, weights[:, a], marker="o", markersize=3, color=colours[a], label=f"agent {a}")
    for s in frame_steps:
        ax.axvline(s, color="0.6", linestyle=":", linewidth=1)
    ax.set_xlim(-0.5, t_len - 0.5)
    lo, hi = float(weights.min()), float(weights.max())
    ax.set_ylim(min(0.0, lo - 0.05), max(1.0, hi + 0.05))
    ax.set_xlabel("time step")
    ax.set_ylabel("mixing weight")
    ax.legend(loc="best", fontsize=8)
    info = _task_info(task)
    ax.set_title(title or f"Mix-MATE mixing weights, {task} (variant {info.variants[variant]}), episode {episode}", fontsize=10)
    for j, s in enumerate(frame_steps):
        fa = fig.add_subplot(grid[1, j])
        fa.imshow(shown[s])
        fa.set_title(f"t = {s}", fontsize=9)
        fa.set_xticks([])
        fa.set_yticks([])
    _save(fig, png, pdf)
    return MixingResult(episode, variant, steps, weights, frame_steps, source, png, pdf, notes)


# ----------------------------------------------------------------------------------------------
# running mate-rt


def _run_mate_rt(binary: Path, args: list[str], timeout: float) -> str:
    cmd = [str(binary), *args]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False, env=runtime_environment())
    except OSError as err:
        raise AnalysisError(f"cannot run {binary}: {err}") from None
    except subprocess.TimeoutExpired:
        raise AnalysisError(f"`{' '.join(cmd)}` did not finish within {timeout:g} s") from None
    if done.returncode != 0:
        msg = done.stderr.strip() or done.stdout.strip() or f"exit code {done.returncode}"
        raise AnalysisError(f"`mate-rt {args[0]}` failed: {msg}")
    return done.stdout


@dataclass
class BundleAnalysis:
    """What :func:`analyse_bundle` wrote."""

    embeddings: Path
    tsne: TsneResult
    mixing: MixingResult | None
    gif: Path | None
    notes: list[str]


def analyse_bundle(
    bundle: str | os.PathLike[str],
    task: str | None,
    out_dir: str | os.PathLike[str],
    episodes: int = 16,
    seed: int = 0,
    mate_rt: str | os.PathLike[str] | None = None,
    *,
    greedy: bool = True,
    episode: int = 0,
    n_frames: int = 5,
    mu_only: bool = False,
    per: str = "row",
    max_points: int = 5000,
    timeout: float = 600.0,
) -> BundleAnalysis:
    """Embed ``episodes`` episodes of a team bundle with ``mate-rt`` and draw the figures.

    Writes ``out_dir/embeddings.csv`` (``mate-rt embed``), ``tsne.png/.pdf`` and, for a Mix-MATE
    team, ``episode_E.gif`` (``mate-rt render --seed render_seed(seed, E)``, same greedy/sampled
    mode) and ``mixing.png/.pdf``. The GIF is used for the frames when it is pixel-identical to
    the Python replay of the recorded episode, else the replay's frames are (noted in ``notes``;
    e.g. sampled actions, whose random streams differ between a batch of ``episodes`` envs and
    one env). ``task`` None: the bundle's own task.
    """
    bundle = Path(bundle)
    out = Path(out_dir)
    manifest_path = bundle / "manifest.json"
    if not bundle.is_dir():
        what = "is not a folder" if os.path.lexists(bundle) else "does not exist"
        hint = repo_hint(bundle) or "; pass the folder of a team bundle (`mate export RUN --out DIR` writes one)"
        raise AnalysisError(f"team bundle {shown_path(bundle)} {what}{hint}")
    if not os.path.lexists(manifest_path):
        raise AnalysisError(
            f"{shown_path(bundle)} is not a team bundle (no manifest.json); pass a bundle's folder, or write one with `mate export RUN --out {bundle}`"
        )
    from mate.export.bundle import read_manifest

    try:  # a regular file under the manifest size cap, a JSON object (not a list: a traceback)
        manifest = read_manifest(bundle)
    except MateError as err:
        raise AnalysisError(f"cannot read the manifest of {shown_path(bundle)}: {err}") from None
    task = task or str(manifest.get("task", ""))
    if not task:
        raise AnalysisError(f"{manifest_path} names no task; pass one")
    _task_info(task)
    if episodes < 1:
        raise AnalysisError(f"episodes must be at least 1, got {episodes}")
    if not 0 <= episode < episodes:
        raise AnalysisError(f"episode {episode} is not among the {episodes} embedded episodes (0..{episodes - 1})")
    binary = find_mate_rt(mate_rt)
    # every output, before minutes of mate-rt work: a link or other non-regular file is refused
    models = manifest.get("models")
    mixer = any(isinstance(m, dict) and m.get("role") == "mixer" for m in (models if isinstance(models, list) else []))
    outputs = ["embeddings.csv", "tsne.png", "tsne.pdf"]
    if mixer:
        outputs += [f"episode_{episode}.gif", "mixing.png", "mixing.pdf"]
    _check_outputs(out, outputs)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise AnalysisError(f"cannot create the output folder {out}: {err.strerror or err}") from None
    notes: list[str] = []

    csv_path = out / "embeddings.csv"
    mode = ["--greedy"] if greedy else []
    _run_mate_rt(
        binary,
        ["embed", str(bundle), "--task", task, "--episodes", str(episodes), "--seed", str(seed), *mode, "--out", str(csv_path)],
        timeout,
    )
    data = load_embeddings(csv_path)
    tsne = tsne_figure(data, task, out, mu_only=mu_only, per=per, max_points=max_points, seed=seed)

    mixing, gif = None, None
    if data.mixing_weight is not None:
        gif = out / f"episode_{episode}.gif"
        limit = _task_info(task).episode_limit
        rseed = render_seed(seed, episode)
        _run_mate_rt(
            binary,
            ["render", "--bundle", str(bundle), "--task", task, *mode, "--seed", str(rseed), "--steps", str(limit), "--out", str(gif)],
            timeout,
        )
        try:
            mixing = mixing_figure(data, task, out, episode=episode, frames=gif, seed=seed, n_frames=n_frames)
        except AnalysisError as err:
            notes.append(f"the rendered GIF was not usable ({err}); frames replayed in Python instead")
            mixing = mixing_figure(data, task, out, episode=episode, frames=None, seed=seed, n_frames=n_frames)
        notes.extend(mixing.notes)
    else:
        notes.append(f"{manifest.get('variant', 'this')} team has no mixer: no mixing-weight figure")
    return BundleAnalysis(csv_path, tsne, mixing, gif, notes)
