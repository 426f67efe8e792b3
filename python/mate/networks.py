"""Torch modules of MAA2C and MATE: recurrent actors, centralised critics, task encoders,
the task decoder and the Mix-MATE mixing network.

Every agent has its own parameters (no sharing), but the agents' networks are evaluated in one
batched call: per-agent weights are stacked along a leading agent axis and applied with
`torch.baddbmm`. Inputs and outputs therefore carry a leading agent axis:
`x  # (agents, batch, features)`. This is the same function as N separate `nn.Linear` /
`nn.GRUCell` modules, without N Python-level calls per step.

Initialisation follows the released code (spec §1.1, §8.15): every linear layer, output layers
included, gets orthogonal weights with gain √2 and zero bias; GRU weights keep PyTorch's default
`U(−1/√H, 1/√H)`.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

GAIN = math.sqrt(2.0)


def init_linear(layer: nn.Linear, gain: float = GAIN) -> nn.Linear:
    """Orthogonal weights with `gain`, zero bias."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers of the given sizes with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=False)):
        if i > 0:
            layers.append(nn.ReLU())
        layers.append(init_linear(nn.Linear(a, b)))
    return nn.Sequential(*layers)


class StackedLinear(nn.Module):
    """`n` independent linear layers applied to `x  # (n, batch, in)` in one batched matmul."""

    def __init__(self, n: int, in_features: int, out_features: int, gain: float = GAIN):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, in_features, out_features))
        self.bias = nn.Parameter(torch.zeros(n, 1, out_features))
        with torch.no_grad():
            for i in range(n):
                w = torch.empty(out_features, in_features)
                nn.init.orthogonal_(w, gain)
                self.weight[i].copy_(w.t())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class StackedGRUCell(nn.Module):
    """`n` independent GRU cells with PyTorch's `nn.GRUCell` equations and default init."""

    def __init__(self, n: int, input_size: int, hidden_size: int):
        super().__init__()
        self.hidden_size = hidden_size
        bound = 1.0 / math.sqrt(hidden_size)
        self.weight_ih = nn.Parameter(torch.empty(n, input_size, 3 * hidden_size).uniform_(-bound, bound))
        self.weight_hh = nn.Parameter(torch.empty(n, hidden_size, 3 * hidden_size).uniform_(-bound, bound))
        self.bias_ih = nn.Parameter(torch.empty(n, 1, 3 * hidden_size).uniform_(-bound, bound))
        self.bias_hh = nn.Parameter(torch.empty(n, 1, 3 * hidden_size).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        gi = torch.baddbmm(self.bias_ih, x, self.weight_ih)  # (n, batch, 3H)
        gh = torch.baddbmm(self.bias_hh, h, self.weight_hh)
        i_r, i_z, i_n = gi.chunk(3, dim=-1)
        h_r, h_z, h_n = gh.chunk(3, dim=-1)
        r = torch.sigmoid(i_r + h_r)
        z = torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * h_n)
        return (1.0 - z) * n + z * h


class RecurrentActors(nn.Module):
    """One recurrent actor per agent: FC128+ReLU → GRUCell128 → FC128+ReLU → FC(actions).

    There is no nonlinearity between the GRU output and the next linear layer (spec §1.1).
    """

    def __init__(self, n_agents: int, input_dim: int, n_actions: int, hidden: int = 128):
        super().__init__()
        self.n_agents, self.hidden = n_agents, hidden
        self.input_fc = StackedLinear(n_agents, input_dim, hidden)
        self.gru = StackedGRUCell(n_agents, hidden, hidden)
        self.output_fc1 = StackedLinear(n_agents, hidden, hidden)
        self.output_fc2 = StackedLinear(n_agents, hidden, n_actions)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x  # (agents, batch, obs_dim + 2d); h  # (agents, batch, hidden) → logits, new h."""
        h_new = self.gru(F.relu(self.input_fc(x)), h)
        logits = self.output_fc2(F.relu(self.output_fc1(h_new)))
        return logits, h_new


class Critics(nn.Module):
    """One centralised critic per agent on the joint observation plus the agent's own task
    embedding: Linear → ReLU → Linear(128) → ReLU → Linear(1)."""

    def __init__(self, n_agents: int, input_dim: int, hidden: int = 128):
        super().__init__()
        self.fc1 = StackedLinear(n_agents, input_dim, hidden)
        self.fc2 = StackedLinear(n_agents, hidden, hidden)
        self.fc3 = StackedLinear(n_agents, hidden, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x  # (agents, batch, joint_obs_dim + 2d) → values  # (agents, batch)."""
        return self.fc3(F.relu(self.fc2(F.relu(self.fc1(x))))).squeeze(-1)


class VaeEncoders(nn.Module):
    """`n` VAE task encoders: FC64+ReLU → GRU64 → FC64+ReLU → FC(2d) = (μ, log σ²).

    Ind/Mix-MATE use one per agent on `[o^i, onehot(a^i), r^i]`; Cen-MATE uses one on the joint
    transition.
    """

    def __init__(self, n: int, input_dim: int, latent_dim: int, hidden: int = 64):
        super().__init__()
        self.n, self.hidden, self.latent_dim = n, hidden, latent_dim
        self.input_fc = StackedLinear(n, input_dim, hidden)
        self.gru = StackedGRUCell(n, hidden, hidden)
        self.output_fc1 = StackedLinear(n, hidden, hidden)
        self.output_fc2 = StackedLinear(n, hidden, 2 * latent_dim)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x  # (n, batch, in); h  # (n, batch, hidden) → μ, log σ²  # (n, batch, d), new h."""
        h_new = self.gru(F.relu(self.input_fc(x)), h)
        out = self.output_fc2(F.relu(self.output_fc1(h_new)))
        mu, logvar = out.split(self.latent_dim, dim=-1)
        return mu, logvar, h_new


class TaskDecoder(nn.Module):
    """Predicts the joint next observation and every agent's reward from a task-embedding
    sample, the joint observation and the joint one-hot actions: FC64 → FC64 → FC(D + N)."""

    def __init__(self, latent_dim: int, joint_obs_dim: int, joint_act_dim: int, n_agents: int, hidden: int = 64):
        super().__init__()
        self.joint_obs_dim = joint_obs_dim
        self.net = mlp([latent_dim + joint_obs_dim + joint_act_dim, hidden, hidden, joint_obs_dim + n_agents])

    def forward(self, z: torch.Tensor, joint_obs: torch.Tensor, joint_act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(torch.cat([z, joint_obs, joint_act], dim=-1))
        return out[..., : self.joint_obs_dim], out[..., self.joint_obs_dim :]


class MixingNetwork(nn.Module):
    """Mix-MATE mixture weights `w = softmax(f_m(o))` over agents from the joint observation:
    FC64+ReLU → FC(N) → softmax (the released code's shape, spec §3)."""

    def __init__(self, joint_obs_dim: int, n_agents: int, hidden: int = 64):
        super().__init__()
        self.net = mlp([joint_obs_dim, hidden, n_agents])

    def forward(self, joint_obs: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.net(joint_obs), dim=-1)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """`θ' ← (1 − τ) θ' + τ θ` for every parameter pair."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)
