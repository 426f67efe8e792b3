"""Learning: a short budget lifts the return well above a random policy's.

The fake-env test always runs; the real-env test runs when `mate._core` is built.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from mate.config.train import make_config  # noqa: E402
from mate.training.loop import train  # noqa: E402

torch.set_num_threads(1)


def _random_return(env_module, task, episodes=200, seed=123):
    env = env_module.VecEnv(task, 10, seed=seed)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    env.pop_episodes()
    rets: list[float] = []
    while len(rets) < episodes:
        env.step(rng.integers(0, env.n_actions, size=(env.num_envs, env.n_agents)))
        rets += [ep["return"] for ep in env.pop_episodes()]
    return float(np.mean(rets[:episodes]))


def _last_returns(run_dir: Path, n: int) -> float:
    rows = list(csv.DictReader(open(run_dir / "episodes.csv")))
    return float(np.mean([float(r["return"]) for r in rows[-n:]]))


def test_learns_fake_gridworld(tmp_path):
    random_ret = _random_return(fake_env.FakeEnvs, "fake-grid-2ag")
    cfg = make_config("fake-grid-2ag", "maa2c", total_steps=20_000, lr=2e-3, eval_episodes=8, tensorboard=False)
    res = train(cfg, tmp_path / "run", env_module=fake_env.FakeEnvs)
    trained = _last_returns(res.run_dir, 100)
    # random ≈ -0.2 (success is rare); the optimum is ≈ 1.95; a broken learner stays near random.
    # With this budget seeds 0-7 all end with a last-100 mean of 0.52-1.94 and a stochastic
    # evaluation of 0.84-1.93 (seed 0: 1.94 / 1.93), so the margins hold for any seed.
    assert random_ret < 0.3
    assert trained > random_ret + 0.5, (random_ret, trained)
    assert res.final_eval["stochastic"] > random_ret + 0.5, res.final_eval


def _real_envs():
    try:
        import mate.envs as me

        me.list_tasks()
        return me
    except Exception:
        return None


@pytest.mark.skipif(_real_envs() is None, reason="mate._core is not built")
def test_learns_real_task(tmp_path):
    me = _real_envs()
    task = "lbf-8x8-2p-2f"
    random_ret = _random_return(me, task)  # ≈ 0.33 (returns are normalised: 1 = all food)
    cfg = make_config(task, "maa2c", total_steps=40_000, lr=1e-3, eval_episodes=8, tensorboard=False)
    res = train(cfg, tmp_path / "run", env_module=me)
    trained = _last_returns(res.run_dir, 100)  # ≈ 0.65 with seed 0
    assert trained > random_ret + 0.15, (random_ret, trained)


@pytest.mark.skipif(_real_envs() is None, reason="mate._core is not built")
@pytest.mark.parametrize("algorithm,profile", [("mix-mate", "paper"), ("cen-mate", "reference")])
def test_real_env_resume_equals_uninterrupted(tmp_path, algorithm, profile):
    me = _real_envs()
    kw = dict(total_steps=600, save_interval=200, eval_interval=300, eval_episodes=2, log_interval=50, tensorboard=False)
    cfg = lambda: make_config("lbf-8x8-2p-2f", algorithm, profile=profile, seed=1, **kw)  # noqa: E731
    train(cfg(), tmp_path / "full", env_module=me)
    with pytest.raises(KeyboardInterrupt):
        train(cfg(), tmp_path / "cut", env_module=fake_env.interrupted_at(me, 500))
    train(cfg(), tmp_path / "cut", resume=True, env_module=me)
    for name in ("episodes.csv", "eval.csv", "metrics.csv"):
        assert (tmp_path / "cut" / name).read_text() == (tmp_path / "full" / name).read_text(), name
