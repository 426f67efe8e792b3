"""MAPPO + Cen-MATE in TorchRL on rware-tiny-2ag, with MATE as a plug-in (mate.interop).

The policy is TorchRL's own (a shared MultiAgentMLP over [observation, task embedding]), the
critic centralised, the PPO loss TorchRL's ClipPPOLoss; MATE adds its encoder as an env transform
(the embedding enters the policy's input without gradients) and its loss as a second LossModule
with its own optimiser, as in the paper.

    .venv/bin/python docs/examples/torchrl_mappo_cen_mate.py --frames 200000
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import CatTensors, TransformedEnv
from torchrl.modules import MultiAgentMLP, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from mate.interop.torchrl_env import MateTorchRLEnv
from mate.interop.torchrl_mate import MateLoss, MateTransform, make_task_embedding


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="rware-tiny-2ag")
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--frames", type=int, default=200_000, help="env steps in all (instances x steps)")
    p.add_argument("--batch", type=int, default=16 * 50, help="env steps per update")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)

    base = MateTorchRLEnv(args.task, args.envs, seed=args.seed)
    mate = make_task_embedding("cen-mate", base)
    env = TransformedEnv(base, MateTransform(mate))
    env.append_transform(
        CatTensors(in_keys=[("agents", "observation"), ("agents", "task_embedding")], out_key=("agents", "policy_input"), del_keys=False)
    )
    n, d, k = base.n_agents, base.vec.obs_dim + mate.emb_dim, base.vec.n_actions

    actor = ProbabilisticActor(
        TensorDictModule(
            MultiAgentMLP(d, k, n_agents=n, centralised=False, share_params=True, depth=2, num_cells=64),
            in_keys=[("agents", "policy_input")],
            out_keys=[("agents", "logits")],
        ),
        in_keys=[("agents", "logits")],
        out_keys=[("agents", "action")],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=("agents", "sample_log_prob"),
        spec=env.full_action_spec["agents", "action"],
    )
    critic = TensorDictModule(
        MultiAgentMLP(d, 1, n_agents=n, centralised=True, share_params=True, depth=2, num_cells=64),
        in_keys=[("agents", "policy_input")],
        out_keys=[("agents", "state_value")],
    )
    ppo = ClipPPOLoss(actor_network=actor, critic_network=critic, entropy_coeff=0.01)
    ppo.set_keys(
        reward=("agents", "reward"),
        action=("agents", "action"),
        sample_log_prob=("agents", "sample_log_prob"),
        value=("agents", "state_value"),
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    ppo.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    mate_loss = MateLoss(mate)
    rl_opt = torch.optim.Adam(ppo.parameters(), lr=5e-4)
    assert mate.optimiser is not None  # make_task_embedding built MATE's own Adam

    collector = Collector(env, actor, frames_per_batch=args.batch, total_frames=args.frames, auto_register_policy_transforms=False)
    last: dict[str, float] = {}
    for i, batch in enumerate(collector):
        with torch.no_grad():
            ppo.value_estimator(batch, params=ppo.critic_network_params, target_params=ppo.target_critic_network_params)
        for _ in range(4):
            out = ppo(batch.reshape(-1))
            rl_opt.zero_grad()
            (out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]).backward()
            torch.nn.utils.clip_grad_norm_(ppo.parameters(), 10.0)
            rl_opt.step()
        m = mate_loss(batch)
        mate.optimiser.zero_grad()
        m["loss_mate"].backward()
        mate.optimiser.step()
        team_reward = batch["next", "agents", "reward"].sum(-2).mean().item()
        last = {"batch": i, "team_reward_per_step": team_reward, "mate_loss": m["loss_mate"].item()}
        if i % 10 == 0:
            print(f"batch {i}: team reward per step {team_reward:.4f}, MATE loss {last['mate_loss']:.3f}", flush=True)
    collector.shutdown()
    return last


if __name__ == "__main__":
    main()
