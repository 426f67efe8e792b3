"""MATE as a TorchRL plug-in: the transform adds the embedding our trainer's acting loop would
compute (same modules, same alignment), the loss is `TaskEmbedding.loss` on the collector's
batch, and a short run with TorchRL's collector and an optimiser makes the MATE loss fall."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("torchrl")

from torchrl.collectors import Collector  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from mate.algo.rollout import EmbeddingRollout  # noqa: E402
from mate.interop.torchrl_env import MateTorchRLEnv  # noqa: E402
from mate.interop.torchrl_mate import MateLoss, MateTransform, make_task_embedding  # noqa: E402


@pytest.mark.parametrize("variant", ["ind-mate", "cen-mate", "mix-mate"])
def test_the_transform_computes_the_trainers_embeddings(variant):
    torch.manual_seed(0)
    base = MateTorchRLEnv("mpe-navigation-pen1", 3, seed=1)
    mate = make_task_embedding(variant, base)
    env = TransformedEnv(base, MateTransform(mate))
    check_env_specs(env, seed=1)
    td = env.rollout(30, break_when_any_done=False)  # crosses the 25-step episode end
    assert td["agents", "task_embedding"].shape == (3, 30, 3, mate.emb_dim)
    assert not td["agents", "task_embedding"].requires_grad
    # our trainer's acting-time embedding on the same transitions
    ours = EmbeddingRollout(mate, 3, 3, 14, mate.profile)
    for t in range(30):
        emb, _ = ours.before_act(td["agents", "observation"][:, t], t)
        torch.testing.assert_close(td["agents", "task_embedding"][:, t], emb, rtol=0, atol=0)
        done = td["next", "done"][:, t].view(-1)
        ours.after_step(
            td["agents", "observation"][:, t], td["agents", "action"][:, t], td["next", "agents", "reward"][:, t].squeeze(-1), done
        )
    assert td["mate_episode_start"][:, 0].all() and td["mate_episode_start"][:, 25].all() and not td["mate_episode_start"][:, 1].any()


def test_mate_loss_falls_when_trained_through_torchrl():
    torch.manual_seed(0)
    base = MateTorchRLEnv("mpe-navigation-pen1", 8, seed=0)
    mate = make_task_embedding("cen-mate", base, lr=3e-3)
    env = TransformedEnv(base, MateTransform(mate))
    loss = MateLoss(mate)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    collector = Collector(env, None, frames_per_batch=8 * 20, total_frames=8 * 20 * 40, auto_register_policy_transforms=False)
    losses = []
    for batch in collector:
        out = loss(batch)
        assert set(out.keys()) >= {"loss_mate", "mate/obs_loss", "mate/rew_loss", "mate/kl_loss"}
        opt.zero_grad()
        out["loss_mate"].backward()
        opt.step()
        losses.append(out["loss_mate"].item())
    collector.shutdown()
    first, last = sum(losses[:5]) / 5, sum(losses[-5:]) / 5
    assert len(losses) == 40 and last < 0.5 * first, (first, last)
    assert all(p.grad is not None for p in mate.encoders.parameters())  # BPTT reached the encoders


def test_the_mappo_cen_mate_example_runs():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[3] / "docs" / "examples" / "torchrl_mappo_cen_mate.py"
    spec = importlib.util.spec_from_file_location("example", path)
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    last = example.main(["--envs", "4", "--frames", "800", "--batch", "200"])
    assert last["batch"] == 3 and last["mate_loss"] > 0
