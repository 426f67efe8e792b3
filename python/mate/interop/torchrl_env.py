"""A TorchRL ``EnvBase`` over :class:`mate.envs.VecEnv`: batch size (E,), one multi-agent group.

The layout of TorchRL's multi-agent tutorials (MAPPO/IPPO) and of BenchMARL:

- ``("agents", "observation")``: float32 (E, N, D);
- ``("agents", "action")``: int64 (E, N), a ``Categorical`` spec over the K actions (one-hot
  actions are turned into indices, so ``OneHotCategorical`` policies work too);
- ``("agents", "reward")``: float32 (E, N, 1), each agent's reward;
- ``"done"``, ``"terminated"``, ``"truncated"``: bool (E, 1), the team's (an episode ends for all
  agents at once), also under ``("agents", ...)`` as (E, N, 1) for losses that read them per agent;
- ``("agents", "variant")``: the layout index of each instance's current episode, as an
  observation key (E, N) for analyses; policies need not read it.

Episodes end without autoreset, as TorchRL expects: a step that ends an episode returns its final
observation, and the collector then calls ``reset`` with a ``"_reset"`` mask, which resets just
those instances (one native call each). Seeding: ``set_seed(s)`` re-seeds instance i with stream i
of ``s``; a seed given to the constructor does the same.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from mate.envs import VecEnv

__all__ = ["MateTorchRLEnv"]


class MateTorchRLEnv(EnvBase):
    """E instances of `task` as a TorchRL env of batch size (E,) with the group ``agents``."""

    def __init__(self, task: str, num_envs: int = 8, seed: int | None = None, device: str | torch.device = "cpu"):
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.vec = VecEnv(task, num_envs, seed=seed, autoreset=False)
        self.task = task
        e, n, d, k = num_envs, self.vec.n_agents, self.vec.obs_dim, self.vec.n_actions
        self.n_agents = n
        info = self.vec.info
        low = torch.as_tensor(np.array(np.broadcast_to(info.obs_low, (e, n, d))), dtype=torch.float32)
        high = torch.as_tensor(np.array(np.broadcast_to(info.obs_high, (e, n, d))), dtype=torch.float32)
        self.observation_spec = Composite(
            agents=Composite(
                observation=Bounded(low=low, high=high, shape=(e, n, d), dtype=torch.float32, device=self.device),
                variant=Unbounded(shape=(e, n), dtype=torch.int64, device=self.device),
                shape=(e, n),
            ),
            shape=(e,),
        )
        self.action_spec = Composite(
            agents=Composite(action=Categorical(k, shape=(e, n), dtype=torch.int64, device=self.device), shape=(e, n)),
            shape=(e,),
        )
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded(shape=(e, n, 1), dtype=torch.float32, device=self.device), shape=(e, n)),
            shape=(e,),
        )
        flag = Categorical(2, shape=(e, 1), dtype=torch.bool, device=self.device)
        agent_flag = Categorical(2, shape=(e, n, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(),
            terminated=flag.clone(),
            truncated=flag.clone(),
            agents=Composite(done=agent_flag.clone(), terminated=agent_flag.clone(), truncated=agent_flag.clone(), shape=(e, n)),
            shape=(e,),
        )
        self._seed = seed

    def _observation(self, obs: np.ndarray) -> TensorDict:
        e, n = self.batch_size[0], self.n_agents
        variants = torch.as_tensor(self.vec.variant_indices()).view(e, 1).expand(e, n)
        return TensorDict(
            {"observation": torch.tensor(obs, device=self.device), "variant": variants.clone().to(self.device)},
            batch_size=(e, n),
            device=self.device,
        )

    def _flags(self, terminated: np.ndarray, truncated: np.ndarray) -> dict[str, Any]:
        e, n = self.batch_size[0], self.n_agents
        term = torch.as_tensor(terminated.copy(), device=self.device).view(e, 1)
        trunc = torch.as_tensor(truncated.copy(), device=self.device).view(e, 1)
        done = term | trunc
        per_agent = {k: v.view(e, 1, 1).expand(e, n, 1).clone() for k, v in (("done", done), ("terminated", term), ("truncated", trunc))}
        return {"done": done, "terminated": term, "truncated": trunc, "agents": per_agent}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:  # noqa: ARG002 - TorchRL's signature
        e = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or bool(mask.all()):
            obs = self.vec.reset(seed=self._seed)
            self._seed = None  # later full resets continue the streams
        else:
            for i in torch.nonzero(mask.view(e), as_tuple=False).view(-1).tolist():
                self.vec.reset_env(i)
            obs = self.vec.obs
        self.vec.pop_episodes()
        none = np.zeros(e, dtype=bool)
        out = TensorDict({**self._flags(none, none)}, batch_size=(e,), device=self.device)
        out["agents"].batch_size = torch.Size([e, self.n_agents])
        out["agents"].update(self._observation(obs))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(("agents", "action"))
        if action.dim() == 3:  # one-hot
            action = action.argmax(-1)
        obs, rewards, terminated, truncated = self.vec.step(action.to("cpu", torch.int64).numpy())
        e = self.batch_size[0]
        out = TensorDict(self._flags(terminated, truncated), batch_size=(e,), device=self.device)
        out["agents"].batch_size = torch.Size([e, self.n_agents])
        out["agents"].update(self._observation(obs))
        out["agents", "reward"] = torch.tensor(rewards, device=self.device).unsqueeze(-1)
        self.vec.pop_episodes()
        return out

    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed
        if seed is not None:
            self.vec.reset(seed=seed)
            self._seed = None
