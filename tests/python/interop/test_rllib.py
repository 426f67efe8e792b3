"""The RLlib adapters (mate.interop.rllib_env) inside RLlib 2.60's new API stack: RLlib's own
multi-agent env checker, step-for-step equality with the VecEnv they wrap (under the
"next_step" autoreset RLlib's runners expect), RLlib's EnvRunners sampling them, and short PPO
runs of each path."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from mate import envs

pytest.importorskip("ray.rllib")
pytest.importorskip("torch")

TASKS = ["lbf-8x8-2p-2f", "mpe-navigation-pen1", "rware-tiny-2ag", "bpush-small-2ag"]


def test_multi_agent_env_passes_rllibs_checker():
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    from mate.interop.rllib_env import MateMultiAgentEnv

    for task in TASKS:
        env = MateMultiAgentEnv({"task": task, "seed": 3})
        check_multiagent_environments(env)
        info = envs.task_info(task)
        assert env.possible_agents == [f"agent_{i}" for i in range(info.n_agents)]
        assert env.get_observation_space("agent_0").shape == (info.obs_dim,)
        assert env.get_action_space("agent_1").n == info.n_actions
        env.close()
    with pytest.raises(ValueError, match="must name the task"):
        MateMultiAgentEnv({})


def test_multi_agent_env_steps_like_the_pettingzoo_env_and_ends_with_all():
    from mate.interop.rllib_env import MateMultiAgentEnv

    env, ref = MateMultiAgentEnv({"task": "mpe-navigation-pen1"}), envs.make("mpe-navigation-pen1")
    obs, _ = env.reset(seed=7)
    r_obs, _ = ref.reset(seed=7)
    rng = np.random.default_rng(0)
    for t in range(25):
        acts = {a: int(rng.integers(5)) for a in env.agents}
        obs, rew, term, trunc, _ = env.step(acts)
        r_obs, r_rew, _, r_trunc, _ = ref.step(acts)
        assert all(np.array_equal(obs[a], r_obs[a]) for a in r_obs) and rew == r_rew
        assert trunc["__all__"] == (t == 24) == all(r_trunc.values()) and term["__all__"] is False
    assert env.agents == []


def _drive(env_step, env_reset, task: str, e: int, seed: int, steps: int):
    """Step a next-step adapter (`env_step(actions (E, N), starting (E,)) -> obs (E, N, D), rewards
    (E, N), terminated, truncated`) and a VecEnv side by side and compare: instance i's k-th real
    step (its k-th action) must match the VecEnv's k-th step of row i; the step after an episode
    end returns the VecEnv's reset observation. Returns the number of episode ends."""
    ref = envs.VecEnv(task, e, seed=seed)
    np.testing.assert_array_equal(env_reset(seed), ref.reset(seed=seed))
    n, k = ref.n_agents, ref.n_actions
    acts = np.random.default_rng(seed).integers(0, k, size=(steps + 1, e, n))
    # the VecEnv's rows, step by step: what instance i shows after its k-th step
    ref_rows = []
    for a in acts:
        obs, rew, term, trunc = ref.step(a)
        done = term | trunc
        ref_rows.append((np.where(done[:, None, None], ref.final_obs, obs).copy(), rew.copy(), term.copy(), trunc.copy(), obs.copy()))
    count = np.zeros(e, dtype=int)  # real steps so far per instance
    starting = np.zeros(e, dtype=bool)
    ends = 0
    for _ in range(steps):
        a = acts[np.minimum(count, steps), np.arange(e)]
        obs, rew, term, trunc = env_step(a, starting)
        for i in range(e):
            if starting[i]:  # the reset step: the VecEnv's observation after the ending step
                np.testing.assert_array_equal(obs[i], ref_rows[count[i] - 1][4][i])
                assert rew[i].sum() == 0 and not term[i] and not trunc[i]
                continue
            r_obs, r_rew, r_term, r_trunc, _ = ref_rows[count[i]]
            np.testing.assert_array_equal(obs[i], r_obs[i])
            np.testing.assert_array_equal(rew[i], r_rew[i])
            assert (term[i], trunc[i]) == (r_term[i], r_trunc[i])
            count[i] += 1
        starting = term | trunc
        ends += int(starting.sum())
    return ends


@pytest.mark.parametrize("task", TASKS)
def test_vector_multi_agent_env_steps_like_the_vecenv(task):
    from mate.interop.rllib_env import MateVectorMultiAgentEnv

    e = 6
    env = MateVectorMultiAgentEnv(task, e, seed=5)
    agents = env.agents
    assert len(env.envs) == e and env.envs[2].get_observation_space("agent_0") == env.single_observation_spaces["agent_0"]
    assert env.single_action_space["agent_1"].n == envs.task_info(task).n_actions

    def reset(seed):
        obs, infos = env.reset(seed=seed)
        assert len(infos) == e
        return np.stack([np.stack([o[a] for a in agents]) for o in obs])

    def step(a, starting):
        actions = [{} if starting[i] else {ag: a[i, j] for j, ag in enumerate(agents)} for i in range(e)]
        obs, rew, term, trunc, infos = env.step(actions)
        assert all(t["__all__"] == t["agent_0"] for t in term) and all(t["__all__"] == t["agent_0"] for t in trunc)
        assert all(env.single_observation_space.contains(o) for o in obs)
        return (
            np.stack([np.stack([o[ag] for ag in agents]) for o in obs]),
            np.array([[r[ag] for ag in agents] for r in rew], dtype=np.float32),
            np.array([t["__all__"] for t in term]),
            np.array([t["__all__"] for t in trunc]),
        )

    steps = 120 if task != "rware-tiny-2ag" else 30  # rware: 500-step episodes
    ends = _drive(step, reset, task, e, 5, steps)
    if task == "lbf-8x8-2p-2f":  # early ends put some instances out of phase: the put-back path ran
        assert ends >= e and env.batch.juggled_steps > 0
    env.close()


def test_team_vector_env_steps_like_the_vecenv():
    import gymnasium

    from mate.interop.rllib_env import MateTeamVectorEnv

    task, e = "lbf-8x8-2p-2f", 6
    env = MateTeamVectorEnv({"task": task, "num_envs": e, "seed": 1})
    info = envs.task_info(task)
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    assert env.single_observation_space.shape == (info.n_agents * info.obs_dim,) and env.action_space.shape == (e, info.n_agents)

    def reset(seed):
        obs, _ = env.reset(seed=seed)
        assert env.observation_space.contains(obs)
        return obs.reshape(e, info.n_agents, -1)

    def step(a, starting):  # noqa: ARG001 - the env ignores the starting rows' actions itself
        obs, team, term, trunc, infos = env.step(a)
        np.testing.assert_allclose(team, infos["agent_rewards"].sum(1), rtol=1e-6)
        return obs.reshape(e, info.n_agents, -1), infos["agent_rewards"], term, trunc

    assert _drive(step, reset, task, e, 1, 120) >= e
    env.close()


def _episode_checks(episodes, limit: int) -> int:
    """The finished episodes (chunks whose episode ended) end at the limit when truncated and terminate
    when they end before it. One that ends at the limit may have terminated there (LBF's last food taken at
    the last step): the envs report that as terminated, not truncated, so the critic does not bootstrap it.
    (RLlib's MultiAgentEpisode also sets is_terminated on a truncated episode once every agent is done, so
    is_terminated alone says nothing at the limit.)"""
    done = [ep for ep in episodes if ep.is_done]
    for ep in done:
        length = ep.env_t if hasattr(ep, "env_t") else ep.t  # multi-agent / single-agent episodes
        flags = (length, ep.is_terminated, ep.is_truncated)
        assert 0 < length <= limit and (length == limit or (ep.is_terminated and not ep.is_truncated)), flags
    return len(done)


def test_rllib_env_runners_sample_the_batched_envs():
    """RLlib's runners themselves (no Ray cluster needed): random actions and the PPO module."""
    import torch
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    from mate.interop.rllib_env import MateMultiAgentEnvRunner, MateTeamVectorEnv, MateVectorMultiAgentEnv, multi_agent_config, team_config

    torch.set_num_threads(1)
    task, e = "lbf-8x8-2p-2f", 4
    runner = MateMultiAgentEnvRunner(config=multi_agent_config(PPOConfig(), task, num_envs=e, seed=0))
    assert isinstance(runner.env, MateVectorMultiAgentEnv) and runner.num_envs == e
    for random_actions in (True, False):
        episodes = runner.sample(num_timesteps=240, random_actions=random_actions)
        assert sum(ep.env_steps() for ep in episodes) >= 240
        assert _episode_checks(episodes, 50) >= e
        for ep in episodes:
            assert set(ep.agent_ids) == {"agent_0", "agent_1"} and {ep.module_for(a) for a in ep.agent_ids} == {"shared"}
    runner.stop()
    per_agent = multi_agent_config(PPOConfig(), task, num_envs=e, shared_policy=False)
    runner = MateMultiAgentEnvRunner(config=per_agent)
    episodes = runner.sample(num_timesteps=60)
    assert {ep.module_for("agent_1") for ep in episodes} == {"agent_1"}
    runner.stop()
    runner = SingleAgentEnvRunner(config=team_config(PPOConfig(), task, num_envs=e, seed=0))
    assert isinstance(runner.env.unwrapped, MateTeamVectorEnv) and runner.num_envs == e
    episodes = runner.sample(num_timesteps=240)
    assert sum(len(ep) for ep in episodes) >= 240 and _episode_checks(episodes, 50) >= e
    runner.stop()


@pytest.fixture(scope="module")
def ray_cluster():
    import ray

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


@pytest.mark.slow
@pytest.mark.parametrize("path", ["multi-agent-batched", "multi-agent-dict", "team"])
def test_ppo_trains_on_each_path(ray_cluster, path):
    import torch
    from ray.rllib.algorithms.ppo import PPOConfig

    from mate.interop.rllib_env import multi_agent_config, team_config

    torch.set_num_threads(1)
    config = PPOConfig()
    if path == "team":
        config = team_config(config, "lbf-8x8-2p-2f", num_envs=4, seed=0)
    else:
        config = multi_agent_config(config, "lbf-8x8-2p-2f", num_envs=4, batched=path == "multi-agent-batched", seed=0)
    config = config.env_runners(num_env_runners=0).training(train_batch_size_per_learner=200, minibatch_size=100, num_epochs=2)
    algo = config.build_algo()
    try:
        for _ in range(2):
            result = algo.train()
    finally:
        algo.stop()
    assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 400
    (module,) = result["learners"].keys() - {"__all_modules__"}
    learner = result["learners"][module]
    assert learner["num_module_steps_trained"] > 0
    for key in ("total_loss", "policy_loss", "vf_loss"):
        assert math.isfinite(float(learner[key])), (key, learner[key])
