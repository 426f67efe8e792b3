"""Embedding analysis (`mate.analysis`, `mate tsne` / `mixing` / `analyse`): loading and
validating `mate-rt embed` files, the t-SNE figure, the mixing-weight figure and which episode
its frames show, and end to end with the mate-rt binary on committed bundles."""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("sklearn")
pytest.importorskip("PIL")
envs = pytest.importorskip("mate.envs")

from mate.analysis import embeddings as analysis  # noqa: E402
from mate.cli import analysis as analysis_cli  # noqa: E402
from mate.errors import AnalysisError, ExportError, MateError  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
MULTI = "rware-tiny-2ag"  # 2 agents, 8 variants (layouts)
SMALL = "lbf-8x8-2p-2f"  # 2 agents, 6 actions, episodes of at most 50 steps


def write_embed_csv(path: Path, rows: list[dict], latent: int, mixing: bool = False) -> Path:
    cols = ["episode", "step", "agent", "variant", "action"] + [f"mu_{j}" for j in range(latent)] + [f"logvar_{j}" for j in range(latent)]
    if mixing:
        cols.append("mixing_weight")
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            line = [r["episode"], r["step"], r["agent"], r["variant"], r["action"], *r["mu"], *r["logvar"]]
            if mixing:
                line.append(r["mixing_weight"])
            w.writerow(line)
    return path


def synthetic_rows(variants=(0, 3), episodes_per_variant=2, steps=12, n_agents=2, latent=3, spread=10.0, seed=0) -> list[dict]:
    """Embeddings around a far-apart centre per variant, as `mate-rt embed` lays them out."""
    rng = np.random.default_rng(seed)
    rows, ep = [], 0
    for k, v in enumerate(variants):
        centre = np.full(latent, spread * k)
        for _ in range(episodes_per_variant):
            for t in range(steps):
                w = rng.dirichlet(np.ones(n_agents))
                for a in range(n_agents):
                    mu = centre + rng.normal(0, 0.5, latent)
                    lv = -1.0 - 0.1 * k + rng.normal(0, 0.05, latent)
                    rows.append(
                        dict(episode=ep, step=t, agent=a, variant=v, action=int(rng.integers(5)), mu=mu, logvar=lv, mixing_weight=w[a])
                    )
            ep += 1
    return rows


@pytest.fixture
def two_variant_csv(tmp_path: Path) -> Path:
    return write_embed_csv(tmp_path / "emb.csv", synthetic_rows(), latent=3, mixing=True)


def png_pdf_valid(res) -> None:
    assert res.png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert res.pdf.read_bytes()[:5] == b"%PDF-"
    from PIL import Image

    with Image.open(res.png) as im:
        im.verify()


# --------------------------------------------------------------------------------------- loading


def test_load_csv_and_jsonl_agree(tmp_path: Path):
    rows = synthetic_rows(steps=4)
    a = analysis.load_embeddings(write_embed_csv(tmp_path / "e.csv", rows, latent=3, mixing=True))
    with (tmp_path / "e.jsonl").open("w") as f:
        for r in rows:
            rec = {k: r[k] for k in ("episode", "step", "agent", "variant", "action")}
            rec.update(mu=list(r["mu"]), logvar=list(r["logvar"]), mixing_weight=r["mixing_weight"])
            f.write(json.dumps(rec) + "\n")
    b = analysis.load_embeddings(tmp_path / "e.jsonl")
    assert a.n_rows == b.n_rows == len(rows)
    assert a.latent_dim == 3 and a.n_agents == 2 and a.episodes == [0, 1, 2, 3]
    for name in ("episode", "step", "agent", "variant", "action"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_allclose(a.mu, b.mu)
    np.testing.assert_allclose(a.logvar, b.logvar)
    np.testing.assert_allclose(a.mixing_weight, b.mixing_weight)
    assert a.features().shape == (len(rows), 6) and a.features(mu_only=True).shape == (len(rows), 3)


def test_no_mixing_column_means_none(tmp_path: Path):
    d = analysis.load_embeddings(write_embed_csv(tmp_path / "e.csv", synthetic_rows(steps=3), latent=2 + 1))
    assert d.mixing_weight is None


@pytest.mark.parametrize(
    "content,match",
    [
        ("", "is empty"),
        ("episode,step,agent,variant,action,mu_0,logvar_0\n", "no rows"),
        ("episode,step,agent,action,mu_0,logvar_0\n0,0,0,1,0.5,0.1\n", "lacks the column.*variant"),
        ("episode,step,agent,variant,action\n0,0,0,0,1\n", r"lacks the column.*mu_0\.\..*logvar_0"),
        ("episode,step,agent,variant,action,mu_0,mu_1,logvar_0\n0,0,0,0,1,0.5,0.5,0.1\n", "2 mu_\\* but 1 logvar_\\*"),
        ("episode,step,agent,variant,action,mu_0,mu_2,logvar_0,logvar_2\n0,0,0,0,1,0,0,0,0\n", "without gaps"),
        ("episode,step,agent,variant,action,mu_0,logvar_0\n0,0,0,0,1,abc,0.1\n", "line 2: not a number"),
        ("episode,step,agent,variant,action,mu_0,logvar_0\n0,0,0,0,1,0.5\n", "line 2: 6 fields, expected 7"),
        ("episode,step,agent,variant,action,mu_0,logvar_0\n0,-1,0,0,1,0.5,0.1\n", "column step has negative"),
        ("episode,step,agent,variant,action,mu_0,logvar_0\n0,0,0,0,1,nan,0.1\n", "NaN"),
    ],
)
def test_malformed_csv(tmp_path: Path, content: str, match: str):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    with pytest.raises(AnalysisError, match=match) as err:
        analysis.load_embeddings(p)
    assert isinstance(err.value, MateError) and str(p) in str(err.value)


@pytest.mark.parametrize(
    "content,match",
    [
        ("\n\n", "is empty"),
        ("{not json\n", "line 1: not JSON"),
        ('{"episode": 0, "step": 0, "agent": 0, "variant": 0, "action": 1, "mu": [0.1]}\n', "lacks the key.*logvar"),
        ('{"episode": 0, "step": 0, "agent": 0, "variant": 0, "action": 1, "mu": [0.1], "logvar": [0.1, 0.2]}\n', "must both have"),
    ],
)
def test_malformed_jsonl(tmp_path: Path, content: str, match: str):
    p = tmp_path / "bad.jsonl"
    p.write_text(content)
    with pytest.raises(AnalysisError, match=match):
        analysis.load_embeddings(p)


def write_embed_parquet(path: Path, rows: list[dict], latent: int, mixing: bool = False, **overrides) -> Path:
    """The table `mate-rt embed --format parquet` writes (INT64 ids, FLOAT values), via pyarrow."""
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    cols: dict = {k: pa.array([r[k] for r in rows], pa.int64()) for k in ("episode", "step", "agent", "variant", "action")}
    for j in range(latent):
        cols[f"mu_{j}"] = pa.array([float(r["mu"][j]) for r in rows], pa.float32())
    for j in range(latent):
        cols[f"logvar_{j}"] = pa.array([float(r["logvar"][j]) for r in rows], pa.float32())
    if mixing:
        cols["mixing_weight"] = pa.array([float(r["mixing_weight"]) for r in rows], pa.float32())
    cols.update(overrides)
    pq.write_table(pa.table({k: v for k, v in cols.items() if v is not None}), path, compression="zstd")
    return path


def test_load_parquet_agrees_with_csv(tmp_path: Path):
    rows = synthetic_rows(steps=4)
    a = analysis.load_embeddings(write_embed_csv(tmp_path / "e.csv", rows, latent=3, mixing=True))
    b = analysis.load_embeddings(write_embed_parquet(tmp_path / "e.parquet", rows, latent=3, mixing=True))
    assert a.n_rows == b.n_rows == len(rows) and b.latent_dim == 3
    for name in ("episode", "step", "agent", "variant", "action"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert getattr(b, name).dtype == np.int64
    # Parquet holds float32, as mate-rt computes them
    np.testing.assert_allclose(a.mu, b.mu, rtol=1e-6)
    np.testing.assert_allclose(a.mixing_weight, b.mixing_weight, rtol=1e-6)
    none = analysis.load_embeddings(write_embed_parquet(tmp_path / "n.pq", rows, latent=3))
    assert none.mixing_weight is None


def test_malformed_parquet(tmp_path: Path):
    pa = pytest.importorskip("pyarrow")
    rows = synthetic_rows(steps=2)
    cases = [
        ({"variant": None}, "lacks the column.*variant"),
        ({"mu_1": None, "mu_2": None}, r"1 mu_\* but 3 logvar_\*"),
        ({"step": pa.array([None] * len(rows), pa.int64())}, f"column step has {len(rows)} missing values"),
        ({"agent": pa.array(["a"] * len(rows))}, "column agent has type string, expected integers"),
        ({"mu_0": pa.array([float("nan")] * len(rows), pa.float32())}, "NaN"),
    ]
    for i, (override, match) in enumerate(cases):
        p = write_embed_parquet(tmp_path / f"bad{i}.parquet", rows, latent=3, **override)
        with pytest.raises(AnalysisError, match=match) as err:
            analysis.load_embeddings(p)
        assert str(p) in str(err.value)
    empty = write_embed_parquet(tmp_path / "empty.parquet", [], latent=2)
    with pytest.raises(AnalysisError, match="no rows"):
        analysis.load_embeddings(empty)
    truncated = tmp_path / "cut.parquet"
    truncated.write_bytes((tmp_path / "bad0.parquet").read_bytes()[:40])
    with pytest.raises(AnalysisError, match="not a readable Parquet file"):
        analysis.load_embeddings(truncated)


def test_parquet_without_pyarrow_names_the_extra(tmp_path: Path, monkeypatch):
    import sys

    p = write_embed_parquet(tmp_path / "e.parquet", synthetic_rows(steps=2), latent=3)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)  # `import pyarrow.parquet` now fails
    with pytest.raises(AnalysisError, match=r"needs pyarrow: pip install -r requirements/analysis.txt"):
        analysis.load_embeddings(p)


def test_formats_by_extension_then_by_contents(tmp_path: Path):
    """`mate tsne out/emb.parquet` used to die in a UnicodeDecodeError (every non-.jsonl file
    was read as CSV). Known extensions choose the reader; other names are recognised by their
    first bytes; anything else is a clear error."""
    rows = synthetic_rows(steps=2)
    parquet = write_embed_parquet(tmp_path / "e.parquet", rows, latent=3)
    for name, source in (("e.out", parquet), ("c.txt", write_embed_csv(tmp_path / "e.csv", rows, latent=3))):
        (tmp_path / name).write_bytes(source.read_bytes())
        assert analysis.load_embeddings(tmp_path / name).n_rows == len(rows)
    (tmp_path / "j.log").write_text('{"episode": 0, "step": 0, "agent": 0, "variant": 0, "action": 1, "mu": [0.1], "logvar": [0.2]}\n')
    assert analysis.load_embeddings(tmp_path / "j.log").latent_dim == 1
    (tmp_path / "x.bin").write_bytes(bytes(range(256)))
    with pytest.raises(AnalysisError, match=r"unknown extension '\.bin' and contents that are not CSV, JSONL or Parquet"):
        analysis.load_embeddings(tmp_path / "x.bin")
    # a Parquet file named .csv: a clear error naming the likely cause, not a UnicodeDecodeError
    (tmp_path / "p.csv").write_bytes(parquet.read_bytes())
    with pytest.raises(AnalysisError, match="is not CSV text .* is it a Parquet file"):
        analysis.load_embeddings(tmp_path / "p.csv")
    assert analysis.load_embeddings(tmp_path / "p.csv", fmt="parquet").n_rows == len(rows)
    with pytest.raises(AnalysisError, match="use 'csv', 'jsonl' or 'parquet'"):
        analysis.load_embeddings(parquet, fmt="feather")


def test_missing_file_says_how_to_make_one(tmp_path: Path):
    with pytest.raises(AnalysisError, match=r"does not exist; write one with `mate-rt embed"):
        analysis.load_embeddings(tmp_path / "nope.csv")
    with pytest.raises(AnalysisError, match="is a folder"):
        analysis.load_embeddings(tmp_path)


def test_file_of_another_task_is_rejected(two_variant_csv: Path, tmp_path: Path):
    with pytest.raises(AnalysisError, match="variant 3 but task lbf-8x8-2p-2f has variants 0..0"):
        analysis.tsne_figure(two_variant_csv, SMALL, tmp_path)
    with pytest.raises(AnalysisError, match="unknown|not registered|task 'no-such-task'"):
        analysis.tsne_figure(two_variant_csv, "no-such-task", tmp_path)


# ------------------------------------------------------------------------------------------ t-SNE


def test_tsne_shape_files_legend_and_opacity(two_variant_csv: Path, tmp_path: Path):
    res = analysis.tsne_figure(two_variant_csv, MULTI, tmp_path / "fig", seed=1)
    n = 2 * 2 * 12 * 2  # variants × episodes × steps × agents
    assert res.coords.shape == (n, 2) and np.isfinite(res.coords).all()
    assert res.label_names == ["ch3", "ch6"]  # task_info(MULTI).variants[0], [3]
    png_pdf_valid(res)
    assert res.png == tmp_path / "fig" / "tsne.png"
    order = np.argsort(res.steps, kind="stable")
    assert np.all(np.diff(res.alpha[order]) >= 0), "opacity must rise with the step"
    assert res.alpha[res.steps == 0].max() < res.alpha[res.steps == res.steps.max()].min()
    assert res.alpha.max() == pytest.approx(1.0) and res.alpha.min() == pytest.approx(0.15)
    # same inputs and seed → the same coordinates
    again = analysis.tsne_figure(two_variant_csv, MULTI, tmp_path / "again", seed=1)
    np.testing.assert_allclose(res.coords, again.coords)


def test_step_alpha_is_monotone():
    steps = np.array([5, 0, 3, 3, 9, 1])
    a = analysis.step_alpha(steps, alpha_min=0.2)
    for i in range(len(steps)):
        for j in range(len(steps)):
            if steps[i] < steps[j]:
                assert a[i] < a[j]
    assert a[steps.argmin()] == pytest.approx(0.2) and a[steps.argmax()] == pytest.approx(1.0)


@pytest.mark.parametrize("mu_only,per", [(False, "row"), (True, "step")])
def test_separable_variants_stay_separated(two_variant_csv: Path, tmp_path: Path, mu_only: bool, per: str):
    res = analysis.tsne_figure(two_variant_csv, MULTI, tmp_path, mu_only=mu_only, per=per, seed=0)
    c = res.coords
    d2 = ((c[:, None, :] - c[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    agreement = (res.labels[d2.argmin(1)] == res.labels).mean()
    assert agreement > 0.9
    if per == "step":
        assert len(c) == 2 * 2 * 12 and (res.agent == -1).all()


def test_agent_average(tmp_path: Path):
    rows = synthetic_rows(variants=(1,), episodes_per_variant=1, steps=6)
    p = write_embed_csv(tmp_path / "e.csv", rows, latent=3)
    d = analysis.load_embeddings(p)
    res = analysis.tsne_figure(d, MULTI, tmp_path, per="step", mu_only=True)
    assert len(res.coords) == 6 and sorted(res.steps.tolist()) == list(range(6))


def test_few_points_clip_perplexity_and_subsample(tmp_path: Path):
    rows = synthetic_rows(variants=(0,), episodes_per_variant=1, steps=4, n_agents=2)
    p = write_embed_csv(tmp_path / "e.csv", rows, latent=3)
    res = analysis.tsne_figure(p, MULTI, tmp_path, perplexity=50)
    assert len(res.coords) == 8 and res.perplexity <= (8 - 1) / 3
    big = write_embed_csv(tmp_path / "big.csv", synthetic_rows(steps=30), latent=3)
    sub = analysis.tsne_figure(big, MULTI, tmp_path, max_points=50, seed=3)
    assert sub.coords.shape == (50, 2) and set(sub.label_names) == {"ch3", "ch6"}
    with pytest.raises(AnalysisError, match="at least 3 points"):
        analysis.tsne_figure(write_embed_csv(tmp_path / "one.csv", rows[:1], latent=3), MULTI, tmp_path)


def test_several_files_in_one_figure(tmp_path: Path):
    a = write_embed_csv(tmp_path / "a.csv", synthetic_rows(variants=(0,), steps=6), latent=3)
    b = write_embed_csv(tmp_path / "b.csv", synthetic_rows(variants=(0,), steps=6, seed=1), latent=3)
    res = analysis.tsne_figure([a, b], [MULTI, SMALL], tmp_path)
    assert res.label_names == [f"{MULTI}: ch3", SMALL]
    assert set(res.source.tolist()) == {0, 1}
    with pytest.raises(AnalysisError, match="2 embedding files but 3 task ids"):
        analysis.tsne_figure([a, b], [MULTI, SMALL, SMALL], tmp_path)


# --------------------------------------------------------------------------- which episode, frames


def test_render_seed_mirrors_the_vector_env_streams():
    """Env i of VecEnv(task, E, seed) — what `mate-rt embed` plays — is a single env built with
    render_seed(seed, i): same variant, same initial observations, same steps."""
    for seed in (0, 7, 2**63 + 5):
        vec = envs.VecEnv(MULTI, 4, seed=seed)
        obs = np.array(vec.reset(seed=seed))
        variants = vec.variant_indices()
        rng = np.random.default_rng(seed % 1000)
        acts = rng.integers(0, 5, size=(6, 4, 2))
        singles = [envs.make(MULTI, seed=analysis.render_seed(seed, i)) for i in range(4)]
        for i, env in enumerate(singles):
            o, info = env.reset()
            assert info[env.possible_agents[0]]["variant"] == variants[i]
            np.testing.assert_array_equal(np.stack([o[a] for a in env.possible_agents]), obs[i])
        for t in range(6):
            nobs = np.array(vec.step(acts[t])[0])
            for i, env in enumerate(singles):
                o = env.step({a: int(acts[t, i, k]) for k, a in enumerate(env.possible_agents)})[0]
                np.testing.assert_array_equal(np.stack([o[a] for a in env.possible_agents]), nobs[i])


def recorded_episode(tmp_path: Path, seed: int, episode: int = 0) -> tuple[Path, list[np.ndarray]]:
    """Play random actions on episode `episode` of `mate-rt embed --seed seed` and write it as an
    embed CSV with made-up embeddings and mixing weights; returns the file and its frames."""
    env = envs.make(SMALL, seed=analysis.render_seed(seed, episode), render_mode="rgb_array")
    _, info = env.reset()
    rng = np.random.default_rng(seed)
    frames, rows, t = [env.render()], [], 0
    while env.agents:
        acts = rng.integers(0, 6, size=2)
        w = rng.dirichlet([1.0, 1.0])
        for a in range(2):
            rows.append(
                dict(
                    episode=episode,
                    step=t,
                    agent=a,
                    variant=0,
                    action=int(acts[a]),
                    mu=rng.normal(size=2),
                    logvar=rng.normal(size=2),
                    mixing_weight=w[a],
                )
            )
        env.step({a: int(acts[k]) for k, a in enumerate(env.possible_agents)})
        frames.append(env.render())
        t += 1
    return write_embed_csv(tmp_path / f"rec{seed}.csv", rows, latent=2, mixing=True), frames


def test_mixing_figure_replays_the_recorded_episode(tmp_path: Path):
    path, frames = recorded_episode(tmp_path, seed=4)
    res = analysis.mixing_figure(path, SMALL, tmp_path / "fig", seed=4, n_frames=4)
    png_pdf_valid(res)
    t_len = len(frames) - 1
    assert res.frames_source == "python-replay"
    assert res.weights.shape == (t_len, 2) and np.allclose(res.weights.sum(1), 1.0)
    assert res.frame_steps[0] == 0 and res.frame_steps[-1] == t_len - 1 and len(res.frame_steps) == min(4, t_len)
    replayed = analysis.replay_frames(SMALL, 4, 0, analysis.load_embeddings(path).episode_table(0)[1], 0)
    assert analysis.check_frames(replayed, frames, tolerance=0) is None
    # another seed replays another episode: other frames (random play runs to the step limit, so
    # the length alone cannot tell; a file whose episode does not end where the replay does is caught)
    other = analysis.replay_frames(SMALL, 5, 0, analysis.load_embeddings(path).episode_table(0)[1], 0)
    assert analysis.check_frames(other, frames) is not None
    cut = [r for r in csv.DictReader(path.open()) if int(r["step"]) < t_len - 1]
    short = tmp_path / "short.csv"
    with short.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(cut[0]))
        w.writeheader()
        w.writerows(cut)
    with pytest.raises(AnalysisError, match=r"did not end after the file's \d+ steps; was --seed 4 the seed given to `mate-rt embed`"):
        analysis.mixing_figure(short, SMALL, tmp_path, seed=4)


def test_mixing_figure_checks_a_gif(tmp_path: Path):
    path, frames = recorded_episode(tmp_path, seed=2)
    good = tmp_path / "good.gif"
    envs.save_gif(good, frames)
    res = analysis.mixing_figure(path, SMALL, tmp_path, frames=good, seed=2)
    assert res.frames_source == "gif" and "pixel-identical" in res.notes[0]
    # a GIF of the single-env episode with the *same* seed number is another episode
    other_path, other = recorded_episode(tmp_path, seed=3)
    bad = tmp_path / "bad.gif"
    if len(other) == len(frames):
        envs.save_gif(bad, other)
    else:  # same length needed to get past the count check to the pixel check
        envs.save_gif(bad, [frames[0][::-1].copy()] + frames[1:])
    with pytest.raises(AnalysisError, match=rf"is not episode 0 .*--seed {analysis.render_seed(2, 0)}"):
        analysis.mixing_figure(path, SMALL, tmp_path, frames=bad, seed=2)
    envs.save_gif(bad, frames[:-1])
    with pytest.raises(AnalysisError, match=r"frames \(= .* steps\) but the episode has"):
        analysis.mixing_figure(path, SMALL, tmp_path, frames=bad, seed=2, verify=False)
    with pytest.raises(AnalysisError, match="does not exist"):
        analysis.mixing_figure(path, SMALL, tmp_path, frames=tmp_path / "none.gif")


def test_mixing_figure_input_errors(two_variant_csv: Path, tmp_path: Path):
    d = analysis.load_embeddings(two_variant_csv)
    with pytest.raises(AnalysisError, match=r"episode 9 is not in the file \(episodes present: 0, 1, 2, 3\)"):
        analysis.mixing_figure(d, MULTI, tmp_path, episode=9, frames=[])
    with pytest.raises(AnalysisError, match="got 3 frames but episode 0 has 12 steps"):
        analysis.mixing_figure(d, MULTI, tmp_path, frames=[np.zeros((4, 4, 3), np.uint8)] * 3)
    ok = analysis.mixing_figure(d, MULTI, tmp_path, episode=1, frames=[np.zeros((8, 8, 3), np.uint8)] * 13)
    assert ok.frames_source == "frames" and ok.weights.shape == (12, 2)
    no_w = write_embed_csv(tmp_path / "nw.csv", synthetic_rows(steps=3), latent=3)
    with pytest.raises(AnalysisError, match="no mixing_weight column"):
        analysis.mixing_figure(no_w, MULTI, tmp_path)
    holes = [r for r in synthetic_rows(steps=5) if not (r["episode"] == 0 and r["step"] == 2 and r["agent"] == 1)]
    with pytest.raises(AnalysisError, match="no row for step 2, agent 1"):
        analysis.mixing_figure(write_embed_csv(tmp_path / "h.csv", holes, latent=3, mixing=True), MULTI, tmp_path, frames=[])


# -------------------------------------------------------------------------------------------- CLI


def parser() -> argparse.ArgumentParser:
    from mate.cli.app import build_parser

    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    if "tsne" not in sub.choices:  # registration not in cli.py yet: test the subcommands alone
        p = argparse.ArgumentParser(prog="mate")
        analysis_cli.register(p.add_subparsers(dest="command", required=True))
    return p


def run_cli(argv: list[str]) -> int:
    from mate.cli.app import build_parser, main

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    if "tsne" in sub.choices:
        return main(argv)
    args = parser().parse_args(argv)
    try:
        return int(args.func(args))
    except MateError as e:
        print(f"mate: error: {e}")
        return 2


def test_cli_options_have_defaults_and_help():
    p = parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    for name in ("tsne", "mixing", "analyse"):
        for action in sub.choices[name]._actions:
            if action.dest != "help" and action.option_strings:
                assert action.help, f"{name} {action.option_strings} has no help"
    args = p.parse_args(["tsne", "x.csv", "--task", MULTI])
    assert (args.out, args.max_points, args.seed, args.mu_only, args.per) == (Path("out/analysis"), 5000, 0, False, "row")
    args = p.parse_args(["analyse", "models/b"])
    assert (args.episodes, args.seed, args.task, args.sampled) == (16, 0, None, False)


def test_cli_tsne_and_mixing(two_variant_csv: Path, tmp_path: Path, capsys):
    assert run_cli(["tsne", str(two_variant_csv), "--task", MULTI, "--out", str(tmp_path), "--mu-only", "--max-points", "60"]) == 0
    assert "t-SNE of 60 points" in capsys.readouterr().out and (tmp_path / "tsne.pdf").is_file()
    path, frames = recorded_episode(tmp_path, seed=1)
    gif = tmp_path / "ep.gif"
    envs.save_gif(gif, frames)
    assert (
        run_cli(["mixing", str(path), "--task", SMALL, "--frames", str(gif), "--seed", "1", "--out", str(tmp_path), "--n-frames", "3"]) == 0
    )
    assert "(gif)" in capsys.readouterr().out and (tmp_path / "mixing.png").is_file()


def test_cli_errors_exit_2(tmp_path: Path, capsys):
    assert run_cli(["tsne", str(tmp_path / "missing.csv"), "--task", MULTI, "--out", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert "mate: error: embedding file" in captured.out + captured.err
    assert run_cli(["analyse", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    captured = capsys.readouterr()
    assert "not a team bundle" in captured.out + captured.err


def test_missing_binary_says_how_to_build(tmp_path: Path, monkeypatch):
    with pytest.raises(ExportError, match="cargo build --release -p mate-cli"):
        analysis.find_mate_rt(tmp_path / "mate-rt")
    monkeypatch.setenv("MATE_RT", str(tmp_path / "nothing"))
    with pytest.raises(ExportError, match="cargo build --release -p mate-cli"):
        analysis.find_mate_rt()


# ------------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def mate_rt() -> Path:
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    binary = next((p for p in (target / "release" / "mate-rt", target / "debug" / "mate-rt") if p.is_file()), None)
    if binary is None:
        pytest.skip(f"mate-rt is not built ({target}/release or debug); run `cargo build --release -p mate-cli`")
    probe = subprocess.run([str(binary), "inspect", str(REPO / "tests/fixtures/tiny_bundle/mix")], capture_output=True, text=True, cwd=REPO)
    if probe.returncode != 0:
        pytest.skip(
            f"mate-rt cannot load the models (ONNX Runtime: set ORT_DYLIB_PATH or install onnxruntime in .venv): {probe.stderr.strip()}"
        )
    return binary


def test_analyse_committed_mix_mate_bundle(tmp_path: Path, mate_rt: Path):
    res = analysis.analyse_bundle(REPO / "models/lbf-8x8-2p-2f-mix-mate", None, tmp_path, episodes=4, seed=0, mate_rt=mate_rt)
    data = analysis.load_embeddings(res.embeddings)
    assert data.episodes == [0, 1, 2, 3] and data.mixing_weight is not None
    assert res.tsne.coords.shape == (data.n_rows, 2)
    png_pdf_valid(res.tsne)
    assert res.mixing is not None and res.gif is not None
    png_pdf_valid(res.mixing)
    # mate-rt render --greedy --seed render_seed(0, 0) shows exactly episode 0 of mate-rt embed --greedy --seed 0
    assert res.mixing.frames_source == "gif", res.notes
    assert len(analysis.read_gif_frames(res.gif)) == len(res.mixing.steps) + 1
    # the trained team ends its episodes early: replaying its actions with another seed is caught
    actions = data.episode_table(0)[1]
    assert len(actions) < analysis._task_info(SMALL).episode_limit
    with pytest.raises(AnalysisError, match="was --seed 1 the seed given"):
        analysis.replay_frames(SMALL, 1, 0, actions, 0)
    np.testing.assert_allclose(res.mixing.weights.sum(1), 1.0, atol=1e-5)


def test_plain_seed_render_is_another_episode_and_is_caught(tmp_path: Path, mate_rt: Path):
    """`mate-rt render --seed S` plays Rng::new(S), not stream 0 of S: the check must notice."""
    bundle = REPO / "models/lbf-8x8-2p-2f-mix-mate"
    csv_path, gif = tmp_path / "e.csv", tmp_path / "r.gif"
    subprocess.run(
        [str(mate_rt), "embed", str(bundle), "--episodes", "2", "--seed", "0", "--greedy", "--out", str(csv_path)],
        check=True,
        capture_output=True,
    )
    subprocess.run(
        [str(mate_rt), "render", "--bundle", str(bundle), "--greedy", "--seed", "0", "--steps", "50", "--out", str(gif)],
        check=True,
        capture_output=True,
    )
    replayed = analysis.replay_frames(SMALL, 0, 0, analysis.load_embeddings(csv_path).episode_table(0)[1], 0)
    if analysis.check_frames(analysis.read_gif_frames(gif), replayed) is not None:
        with pytest.raises(AnalysisError, match="is not episode 0"):
            analysis.mixing_figure(csv_path, SMALL, tmp_path, frames=gif, seed=0)


@pytest.mark.parametrize("variant", ["ind", "cen", "mix"])
def test_analyse_tiny_fixtures(tmp_path: Path, mate_rt: Path, variant: str, capsys):
    bundle = REPO / "tests/fixtures/tiny_bundle" / variant
    argv = ["analyse", str(bundle), "--out", str(tmp_path), "--episodes", "3", "--seed", "2", "--mate-rt", str(mate_rt), "--per", "step"]
    assert run_cli(argv) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "embeddings.csv").is_file() and (tmp_path / "tsne.png").is_file()
    if variant == "mix":
        assert "(gif)" in out and (tmp_path / "mixing.pdf").is_file()
    else:
        assert "no mixer" in out and not (tmp_path / "mixing.png").exists()


def test_rust_written_parquet_reads_back_as_the_csv(tmp_path: Path, mate_rt: Path, capsys):
    """`mate-rt embed` writes zstd-compressed Parquet with the `parquet` crate; pyarrow reads it
    through `load_embeddings` with the CSV's rows, bit for bit in float32; `mate tsne` takes it."""
    pq = pytest.importorskip("pyarrow.parquet")
    bundle = REPO / "tests/fixtures/tiny_bundle/mix"
    for out in ("e.csv", "e.parquet"):
        subprocess.run(
            [str(mate_rt), "embed", str(bundle), "--episodes", "3", "--seed", "5", "--out", str(tmp_path / out)],
            check=True,
            capture_output=True,
        )
    a, b = analysis.load_embeddings(tmp_path / "e.csv"), analysis.load_embeddings(tmp_path / "e.parquet")
    assert a.n_rows == b.n_rows == 3 * 25 * 3
    for name in ("episode", "step", "agent", "variant", "action"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # the CSV prints the shortest text that reads back as the same float32
    np.testing.assert_array_equal(a.mu.astype(np.float32), b.mu.astype(np.float32))
    np.testing.assert_array_equal(a.logvar.astype(np.float32), b.logvar.astype(np.float32))
    np.testing.assert_array_equal(a.mixing_weight.astype(np.float32), b.mixing_weight.astype(np.float32))
    meta = pq.ParquetFile(tmp_path / "e.parquet").metadata
    codecs = {meta.row_group(0).column(j).compression for j in range(meta.num_columns)}
    assert codecs == {"ZSTD"}, codecs
    assert run_cli(["tsne", str(tmp_path / "e.parquet"), "--task", "mpe-navigation-pen1", "--out", str(tmp_path), "--per", "step"]) == 0
    assert "t-SNE of" in capsys.readouterr().out
