"""Torch modules of MAA2C and MATE: recurrent actors, centralised critics, task encoders, the task
decoder and the Mix-MATE mixing network.

Every agent has its own parameters (no sharing), but the agents' networks run in one batched call:
per-agent weights are stacked along a leading agent axis and applied with `torch.baddbmm`. Inputs
and outputs therefore carry a leading agent axis, `x  # (agents, batch, features)`. This is the same
function as N separate `nn.Linear` / `nn.GRUCell` modules without N Python-level calls per step.
Training differentiates these forwards with autograd; there is no other copy of them.

Initialisation follows the released code (docs/training.md, "Networks"): every linear layer, output
layers included, gets orthogonal weights with gain √2 and zero bias; GRU weights keep PyTorch's
default `U(−1/√H, 1/√H)`.
"""

from __future__ import annotations

import math

import torch
from torch import nn

GAIN = math.sqrt(2.0)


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
        if x.dim() == 4:  # (n, T, batch, in): time steps folded into the batch
            n, t, b, f = x.shape
            return torch.baddbmm(self.bias, x.reshape(n, t * b, f), self.weight).view(n, t, b, -1)
        return torch.baddbmm(self.bias, x, self.weight)


class StackedGRUCell(nn.Module):
    """`n` independent GRU cells with PyTorch's `nn.GRUCell` equations and default init.

    The cell is split into its input side (`input_gates`, which needs no hidden state and can run
    on a whole sequence at once) and its recurrent side (`step`); `forward` composes the two.
    """

    def __init__(self, n: int, input_size: int, hidden_size: int):
        super().__init__()
        self.hidden_size = hidden_size
        bound = 1.0 / math.sqrt(hidden_size)
        self.weight_ih = nn.Parameter(torch.empty(n, input_size, 3 * hidden_size).uniform_(-bound, bound))
        self.weight_hh = nn.Parameter(torch.empty(n, hidden_size, 3 * hidden_size).uniform_(-bound, bound))
        self.bias_ih = nn.Parameter(torch.empty(n, 1, 3 * hidden_size).uniform_(-bound, bound))
        self.bias_hh = nn.Parameter(torch.empty(n, 1, 3 * hidden_size).uniform_(-bound, bound))

    def input_gates(self, x: torch.Tensor) -> torch.Tensor:
        """x  # (n, batch, in) → the input side of the gates  # (n, batch, 3H)."""
        return torch.baddbmm(self.bias_ih, x, self.weight_ih)

    def step(self, gi: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """One step from the input gates `gi  # (n, batch, 3H)` and `h  # (n, batch, H)` → new h:
        `r, z = σ(gi_rz + gh_rz)`, `n = tanh(gi_n + r·gh_n)`, `h' = (1 − z)·n + z·h`."""
        hs = self.hidden_size
        gh = torch.baddbmm(self.bias_hh, h, self.weight_hh)
        gi_rz, gi_n = gi.split_with_sizes([2 * hs, hs], dim=-1)
        gh_rz, gh_n = gh.split_with_sizes([2 * hs, hs], dim=-1)
        r, z = torch.sigmoid(gi_rz + gh_rz).chunk(2, dim=-1)
        n = torch.tanh(torch.addcmul(gi_n, r, gh_n))
        return torch.addcmul(n, z, h - n)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        return self.step(self.input_gates(x), h)


class RecurrentMlp(nn.Module):
    """FC+ReLU → GRUCell → FC+ReLU → FC, stacked over `n` agents: the actors and the VAE encoders.

    There is no nonlinearity between the GRU output and the next linear layer (as released).
    `forward` is one step; `unroll` runs a rollout segment, back-propagating through time.
    """

    def __init__(self, n: int, input_dim: int, hidden: int, out_dim: int):
        super().__init__()
        self.n, self.hidden = n, hidden
        self.input_fc = StackedLinear(n, input_dim, hidden)
        self.gru = StackedGRUCell(n, hidden, hidden)
        self.output_fc1 = StackedLinear(n, hidden, hidden)
        self.output_fc2 = StackedLinear(n, hidden, out_dim)

    def head(self, h: torch.Tensor) -> torch.Tensor:
        return self.output_fc2(torch.relu(self.output_fc1(h)))

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x  # (n, batch, in); h  # (n, batch, H) → outputs  # (n, batch, out), new h."""
        h_new = self.gru(torch.relu(self.input_fc(x)), h)
        return self.head(h_new), h_new

    def unroll(self, x: torch.Tensor, h0: torch.Tensor, starts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A segment of T steps from the state `h0` before its first step, with gradients through
        time: x  # (n, T, batch, in), h0  # (n, batch, H), starts  # (T, batch) bool, true where
        step t begins an episode (the state entering it is zeroed, so no gradient crosses an
        episode boundary). Returns outputs  # (n, T, batch, out) and the state after the segment.

        The input layer and the GRU's input side run on the whole segment at once; only the
        recurrent side is sequential. The same function as T calls of `forward`.
        """
        gi = self.gru.input_gates(torch.relu(self.input_fc(x)).flatten(1, 2)).unflatten(1, x.shape[1:3])
        keep = starts.logical_not().to(h0.dtype).unsqueeze(-1)  # (T, batch, 1)
        h, states = h0, []
        for t in range(x.shape[1]):
            h = self.gru.step(gi[:, t], h * keep[t])
            states.append(h)
        return self.head(torch.stack(states, dim=1)), h


class RecurrentActors(RecurrentMlp):
    """One recurrent actor per agent: FC128+ReLU → GRUCell128 → FC128+ReLU → FC(actions)."""

    def __init__(self, n_agents: int, input_dim: int, n_actions: int, hidden: int = 128):
        super().__init__(n_agents, input_dim, hidden, n_actions)
        self.n_agents = n_agents


class VaeEncoders(RecurrentMlp):
    """`n` VAE task encoders: FC64+ReLU → GRU64 → FC64+ReLU → FC(2d) = `[μ, log σ²]`.

    Ind/Mix-MATE use one per agent on `[o^i, onehot(a^i), r^i]`; Cen-MATE uses one on the joint
    transition.
    """

    def __init__(self, n: int, input_dim: int, latent_dim: int, hidden: int = 64):
        super().__init__(n, input_dim, hidden, 2 * latent_dim)
        self.latent_dim = latent_dim

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # type: ignore[override]
        """x  # (n, batch, in); h  # (n, batch, H) → μ, log σ²  # (n, batch, d), new h (the ONNX
        encoder's outputs)."""
        packed, h_new = self.forward_packed(x, h)
        mu, logvar = packed.chunk(2, dim=-1)
        return mu, logvar, h_new

    def forward_packed(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step → `[μ, log σ²]  # (n, batch, 2d)` (what policies and critics receive), new h."""
        return super().forward(x, h)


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
        return self.fc3(torch.relu(self.fc2(torch.relu(self.fc1(x))))).squeeze(-1)


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers of the given sizes with ReLU between them (none after the last); orthogonal
    weights with gain √2, zero biases."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=False)):
        if i > 0:
            layers.append(nn.ReLU())
        layer = nn.Linear(a, b)
        nn.init.orthogonal_(layer.weight, GAIN)
        nn.init.zeros_(layer.bias)
        layers.append(layer)
    return nn.Sequential(*layers)


class TaskDecoder(nn.Module):
    """Predicts the joint next observation and every agent's reward from a task-embedding sample,
    the joint observation and the joint one-hot actions: FC64 → FC64 → FC(N·D + N)."""

    def __init__(self, latent_dim: int, joint_obs_dim: int, joint_act_dim: int, n_agents: int, hidden: int = 64):
        super().__init__()
        self.joint_obs_dim, self.latent_dim = joint_obs_dim, latent_dim
        self.net = mlp([latent_dim + joint_obs_dim + joint_act_dim, hidden, hidden, joint_obs_dim + n_agents])

    def forward(self, z: torch.Tensor, joint_obs: torch.Tensor, joint_act: torch.Tensor) -> torch.Tensor:
        """z  # (S, M, d) samples (S per transition); joint_obs  # (M, N·D), joint_act  # (M, N·K)
        → `[next joint observation, rewards]`  # (S, M, N·D + N)."""
        context = torch.cat([joint_obs, joint_act], dim=-1).expand(z.shape[0], -1, -1)
        return self.net(torch.cat([z, context], dim=-1))


class MixingNetwork(nn.Module):
    """Mix-MATE mixture weights `w = softmax(f_m(o))` over agents from the joint observation.

    `hidden = 0`: a single linear layer with softmax, as the paper describes it. `hidden > 0`: one
    ReLU hidden layer of that width first, the released code's network.
    """

    def __init__(self, joint_obs_dim: int, n_agents: int, hidden: int = 0):
        super().__init__()
        self.net = mlp([joint_obs_dim, hidden, n_agents] if hidden else [joint_obs_dim, n_agents])

    def forward(self, joint_obs: torch.Tensor) -> torch.Tensor:
        """joint_obs  # (M, N·D) → w  # (M, N)."""
        return torch.softmax(self.net(joint_obs), dim=-1)
