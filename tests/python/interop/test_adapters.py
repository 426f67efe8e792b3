"""The batched adapters (mate.interop) inside their clients: each passes its client's own checks
and wrappers, steps exactly like the VecEnv it wraps, and trains briefly with the client's own
algorithm (SB3's PPO, TorchRL's collector + PPO loss, a policy gradient over Gymnasium)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mate import envs

TASKS = ["lbf-8x8-2p-2f", "mpe-navigation-pen1", "rware-tiny-2ag", "bpush-small-2ag"]


def _actions(seed: int, steps: int, e: int, n: int, k: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, k, size=(steps, e, n))


def _reference(task: str, e: int, seed: int, actions: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    vec = envs.VecEnv(task, e, seed=seed)
    vec.reset(seed=seed)
    out = []
    for a in actions:
        obs, rew, term, trunc = vec.step(a)
        out.append((obs.copy(), rew.copy(), term | trunc))
    return out


# ---------------------------------------------------------------------------------------------
# Gymnasium


gym = pytest.importorskip("gymnasium")


@pytest.mark.parametrize("task", TASKS)
def test_gymnasium_vector_env_steps_like_the_vecenv(task):
    from mate.interop.gym_vector import MateVectorEnv

    env = MateVectorEnv(task, 3, seed=5)
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, info = env.reset(seed=5)
    assert obs.shape == env.observation_space.shape and env.observation_space.contains(obs)
    acts = _actions(1, 80, 3, env.vec.n_agents, env.vec.n_actions)
    ref = _reference(task, 3, 5, acts)
    ends = 0
    for a, (r_obs, r_rew, r_done) in zip(acts, ref, strict=True):
        assert env.action_space.contains(a)
        obs, rew, term, trunc, info = env.step(a)
        np.testing.assert_array_equal(obs, r_obs)
        np.testing.assert_array_equal(rew, r_rew.sum(1))
        np.testing.assert_array_equal(term | trunc, r_done)
        if r_done.any():
            ends += 1
            assert info["_final_obs"].tolist() == r_done.tolist() and info["final_obs"].shape == obs.shape
            assert np.all(info["team_episode"]["l"][r_done] > 0)
    if task != "rware-tiny-2ag":  # 500-step episodes
        assert ends > 0
    env.close()


def test_gymnasium_make_vec_wrappers_and_a_short_policy_gradient():
    from mate.interop.gym_vector import register

    ids = register()
    assert "mate/mpe-navigation-pen1" in ids
    env = gym.make_vec(
        "mate/mpe-navigation-pen1",
        num_envs=8,
        vectorization_mode="vector_entry_point",
        autoreset_mode=gym.vector.AutoresetMode.DISABLED,
    )
    env = gym.wrappers.vector.RecordEpisodeStatistics(env)
    env = gym.wrappers.vector.ClipReward(env, min_reward=-5.0, max_reward=5.0)
    d, k = env.single_observation_space.shape[1], int(env.single_action_space.nvec[0])
    torch.manual_seed(0)
    policy = torch.nn.Linear(d, k)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-2)
    obs, _ = env.reset(seed=0)
    before = [p.detach().clone() for p in policy.parameters()]
    episodes = 0
    for _ in range(4):  # REINFORCE over 25-step windows, agents sharing the policy
        logps, rewards = [], []
        for _ in range(25):
            dist = torch.distributions.Categorical(logits=policy(torch.as_tensor(obs, dtype=torch.float32)))
            a = dist.sample()
            logps.append(dist.log_prob(a).sum(-1))
            obs, rew, term, trunc, info = env.step(a.numpy())
            rewards.append(torch.as_tensor(rew, dtype=torch.float32))
            episodes += int(np.sum(info.get("_episode", [])))
            if (term | trunc).any():  # autoreset disabled: reset the ended instances
                obs, _ = env.reset(options={"reset_mask": term | trunc})
        returns = torch.stack(rewards).flip(0).cumsum(0).flip(0)
        loss = -(torch.stack(logps) * (returns - returns.mean())).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert episodes >= 8  # RecordEpisodeStatistics saw the episode ends
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.parameters(), strict=True))
    env.close()


# ---------------------------------------------------------------------------------------------
# Stable-Baselines3


def test_sb3_vec_env_rows_are_agents_and_ppo_trains():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecCheckNan, VecNormalize

    from mate.interop.sb3_vec import MateSb3VecEnv

    task, e = "lbf-8x8-2p-2f", 4
    vec = MateSb3VecEnv(task, e, seed=2)
    n = vec.n_agents
    assert vec.num_envs == e * n and vec.observation_space.shape == (75,)
    vec.seed(2)
    obs = vec.reset()
    acts = _actions(3, 60, e, n, vec.action_space.n)
    ref = _reference(task, e, 2, acts)
    for a, (r_obs, r_rew, r_done) in zip(acts, ref, strict=True):
        vec.step_async(a.reshape(-1))
        obs, rew, done, infos = vec.step_wait()
        np.testing.assert_array_equal(obs, r_obs.reshape(e * n, -1))
        np.testing.assert_array_equal(rew, r_rew.reshape(-1))
        assert done.tolist() == np.repeat(r_done, n).tolist()
        for row in np.flatnonzero(done):
            assert infos[row]["terminal_observation"].shape == (75,) and "episode" in infos[row]
    wrapped = VecNormalize(VecCheckNan(MateSb3VecEnv(task, e, seed=0), raise_exception=True))
    model = PPO("MlpPolicy", wrapped, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=2 * 32 * e * n)
    assert model.num_timesteps >= 2 * 32 * e * n
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))


# ---------------------------------------------------------------------------------------------
# TorchRL


def test_torchrl_env_passes_check_env_specs_and_steps_like_the_vecenv():
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from mate.interop.torchrl_env import MateTorchRLEnv

    for task in TASKS:
        env = MateTorchRLEnv(task, 3, seed=4)
        check_env_specs(env, seed=4)
    env = MateTorchRLEnv("mpe-navigation-pen1", 2, seed=9)
    td = env.reset()
    ref = envs.VecEnv("mpe-navigation-pen1", 2, seed=9, autoreset=False)
    np.testing.assert_array_equal(td["agents", "observation"].numpy(), ref.reset(seed=9))
    acts = _actions(0, 30, 2, 3, 5)
    for t, a in enumerate(acts):
        td["agents", "action"] = torch.as_tensor(a)
        td = env.step(td)
        obs, rew, term, trunc = ref.step(a)
        np.testing.assert_array_equal(td["next", "agents", "observation"].numpy(), obs)
        np.testing.assert_array_equal(td["next", "agents", "reward"].squeeze(-1).numpy(), rew)
        assert td["next", "done"].view(-1).tolist() == (term | trunc).tolist()
        if (term | trunc).any():
            assert t == 24  # MPE episodes are 25 steps
            break
        td = td["next"]


def test_torchrl_collector_and_ppo_loss_train_on_the_env():
    pytest.importorskip("torchrl")
    from tensordict.nn import TensorDictModule
    from torchrl.collectors import Collector
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    from mate.interop.torchrl_env import MateTorchRLEnv

    torch.manual_seed(0)
    env = MateTorchRLEnv("mpe-navigation-pen1", 4, seed=0)
    n, d, k = env.n_agents, env.vec.obs_dim, env.vec.n_actions
    actor_net = MultiAgentMLP(d, k, n_agents=n, centralised=False, share_params=True, depth=1, num_cells=32)
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[("agents", "observation")], out_keys=[("agents", "logits")]),
        in_keys=[("agents", "logits")],
        out_keys=[("agents", "action")],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=("agents", "sample_log_prob"),
        spec=env.full_action_spec["agents", "action"],
    )
    critic = TensorDictModule(
        MultiAgentMLP(d, 1, n_agents=n, centralised=True, share_params=True, depth=1, num_cells=32),
        in_keys=[("agents", "observation")],
        out_keys=[("agents", "state_value")],
    )
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, entropy_coeff=0.01, normalize_advantage=False)
    loss.set_keys(
        reward=("agents", "reward"),
        action=("agents", "action"),
        sample_log_prob=("agents", "sample_log_prob"),
        value=("agents", "state_value"),
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.9)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    collector = Collector(env, actor, frames_per_batch=200, total_frames=600, device="cpu", auto_register_policy_transforms=False)
    before = [p.detach().clone() for p in actor.parameters()]
    batches = 0
    for batch in collector:
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params, target_params=loss.target_critic_network_params)
        out = loss(batch.reshape(-1))
        total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
        assert torch.isfinite(total)
        opt.zero_grad()
        total.backward()
        opt.step()
        batches += 1
    collector.shutdown()
    assert batches == 3
    assert any(not torch.equal(a, b) for a, b in zip(before, actor.parameters(), strict=True))
