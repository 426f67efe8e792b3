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
from typing import cast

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
        self._gate_sizes = [2 * hidden_size, hidden_size]  # (r, z) and n
        bound = 1.0 / math.sqrt(hidden_size)
        self.weight_ih = nn.Parameter(torch.empty(n, input_size, 3 * hidden_size).uniform_(-bound, bound))
        self.weight_hh = nn.Parameter(torch.empty(n, hidden_size, 3 * hidden_size).uniform_(-bound, bound))
        self.bias_ih = nn.Parameter(torch.empty(n, 1, 3 * hidden_size).uniform_(-bound, bound))
        self.bias_hh = nn.Parameter(torch.empty(n, 1, 3 * hidden_size).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """x  # (n, batch, in); h  # (n, batch, H) → new h.

        `r, z = σ(gi_rz + gh_rz)`, `n = tanh(gi_n + r·gh_n)`, `h' = (1 − z)·n + z·h`, the last
        written as `n + z·(h − n)`. This is `nn.GRUCell` in 8 ops instead of 12; the gates are cut
        with `split` (one backward node per tensor, unlike slicing). Per-op overhead, not
        arithmetic, dominates at these sizes.
        """
        sizes = self._gate_sizes
        gi_rz, gi_n = torch.baddbmm(self.bias_ih, x, self.weight_ih).split_with_sizes(sizes, dim=-1)  # (n, batch, 2H), (n, batch, H)
        gh_rz, gh_n = torch.baddbmm(self.bias_hh, h, self.weight_hh).split_with_sizes(sizes, dim=-1)
        r, z = torch.sigmoid(gi_rz + gh_rz).chunk(2, dim=-1)
        n = torch.tanh(torch.addcmul(gi_n, r, gh_n))
        return torch.addcmul(n, z, h - n)


class CachedRecurrentMlp(nn.Module):
    """FC+ReLU → GRUCell → FC+ReLU → FC, stacked over agents (the actors and the VAE encoders):
    `forward` plus the cached forward / hand-written backward used by the training update.
    Subclasses define `input_fc`, `gru`, `output_fc1`, `output_fc2` and `hidden`."""

    input_fc: StackedLinear
    gru: StackedGRUCell
    output_fc1: StackedLinear
    output_fc2: StackedLinear
    hidden: int

    def _weights(self) -> tuple[torch.Tensor, ...]:
        """The parameters in `parameters()` order, looked up once (`nn.Module.__getattr__` costs
        about half a microsecond per submodule or parameter access, ~20 per call here)."""
        cached = self.__dict__.get("_weights_cache")
        if cached is None:
            cached = tuple(self.parameters())
            self.__dict__["_weights_cache"] = cached
        return cached

    def forward_cached(self, x: torch.Tensor, h: torch.Tensor, slot: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """`forward` under no_grad/inference mode, writing the activations the backward needs
        into `slot` (one step of a `RecurrentCache`, see `RecurrentCache.step`). The same ops as
        `forward` (the outputs are bit-identical); returns views of the cache: logits, new h."""
        w1, b1, w_ih, w_hh, b_ih, b_hh, w3, b3, w4, b4 = self._weights()
        hsz = [2 * self.hidden, self.hidden]  # (r, z) and n
        a1 = torch.baddbmm(b1, x, w1, out=slot["a1"]).relu_()
        gi_rz, gi_n = torch.baddbmm(b_ih, a1, w_ih).split_with_sizes(hsz, dim=-1)
        gh_rz, gh_n = torch.baddbmm(b_hh, h, w_hh, out=slot["gh"]).split_with_sizes(hsz, dim=-1)
        rz = torch.add(gi_rz, gh_rz, out=slot["rz"]).sigmoid_()
        r, z = rz.chunk(2, dim=-1)
        n = torch.addcmul(gi_n, r, gh_n, out=slot["n"]).tanh_()
        h_new = torch.addcmul(n, z, h - n, out=slot["h_new"])
        a2 = torch.baddbmm(b3, h_new, w3, out=slot["a2"]).relu_()
        logits = torch.baddbmm(b4, a2, w4, out=slot["logits"])
        return logits, h_new

    def backward_cached(
        self,
        x: torch.Tensor,
        h: torch.Tensor,
        cache: dict[str, torch.Tensor],
        d_logits: torch.Tensor,
        out: list[torch.Tensor] | None = None,
    ) -> list[torch.Tensor]:
        """Gradients of `Σ d_logits · logits` w.r.t. the parameters (in `parameters()` order) from
        the activations `forward_cached` stored; x, h  # (agents, B, ·) the inputs of those steps.

        The hand-written backward of `forward` (the GRU as `h' = n + z (h − n)`,
        `n = tanh(gi_n + r gh_n)`, `(r, z) = σ(gi_rz + gh_rz)`); with the forward already done at
        acting time, the update evaluates no forward. Tested equal to autograd. `out`: tensors
        of the parameters' shapes (e.g. their `.grad`) to write the gradients into (and return)
        instead of new ones."""
        if out is None:
            out = [torch.empty_like(p) for p in self._weights()]
        o_w1, o_b1, o_wih, o_whh, o_bih, o_bhh, o_w3, o_b3, o_w4, o_b4 = out
        hs = self.hidden
        a1, gh_n, rz, n, h_new, a2 = (cache[k] for k in ("a1", "gh", "rz", "n", "h_new", "a2"))
        if gh_n.shape[-1] != hs:  # the full (r, z, n) hidden-side pre-activations
            gh_n = gh_n[..., 2 * hs :]
        r, z = rz.chunk(2, dim=-1)
        _, _, w_ih, _, _, _, w3, _, w4, _ = self._weights()
        with torch.no_grad():
            torch.bmm(a2.mT, d_logits, out=o_w4)
            torch.sum(d_logits, 1, keepdim=True, out=o_b4)
            d_a2 = _relu_backward(torch.bmm(d_logits, w4.mT), a2)
            torch.bmm(h_new.mT, d_a2, out=o_w3)
            torch.sum(d_a2, 1, keepdim=True, out=o_b3)
            d_h = torch.bmm(d_a2, w3.mT)
            # d_gi = [d_pre_rz, d_pre_n], d_gh = [d_pre_rz, d_pre_n · r]
            d_gi = torch.empty(a1.shape[0], a1.shape[1], 3 * hs)
            d_rz, d_pre_n = d_gi.split_with_sizes([2 * hs, hs], dim=-1)
            d_r, d_z = d_rz.chunk(2, dim=-1)
            torch.mul(d_h - d_h * z, 1.0 - n * n, out=d_pre_n)  # ∂/∂(gi_n + r gh_n)
            torch.mul(d_h, h - n, out=d_z)
            torch.mul(d_pre_n, gh_n, out=d_r)
            d_rz.mul_(rz - rz * rz)  # through σ
            d_gh = torch.cat([d_rz, d_pre_n * r], dim=-1)
            torch.bmm(a1.mT, d_gi, out=o_wih)
            torch.sum(d_gi, 1, keepdim=True, out=o_bih)
            torch.bmm(h.mT, d_gh, out=o_whh)
            torch.sum(d_gh, 1, keepdim=True, out=o_bhh)
            d_a1 = _relu_backward(torch.bmm(d_gi, w_ih.mT), a1)
            torch.bmm(x.mT, d_a1, out=o_w1)
            torch.sum(d_a1, 1, keepdim=True, out=o_b1)
        return out


class RecurrentActors(CachedRecurrentMlp):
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
        # submodules are called through `.forward`: `nn.Module.__call__` costs a few µs per call,
        # a sizeable share of a step at these sizes (no hooks are used on them)
        h_new = self.gru.forward(torch.relu(self.input_fc.forward(x)), h)
        logits = self.output_fc2.forward(torch.relu(self.output_fc1.forward(h_new)))
        return logits, h_new


def _relu_backward(grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """`grad · 1[out > 0]` for `out = relu(·)` (autograd's own kernel)."""
    return torch.ops.aten.threshold_backward(grad, out, 0)


class RecurrentCache:
    """Per-step activations of one rollout, stored by `CachedRecurrentMlp.forward_cached` while
    acting (the actors, or the MATE encoders; `logits` holds the last layer's output).

    Each activation is stored as `(agents, T, E, ·)`, so that `flat()` is a view: the
    `(agents, T·E, ·)` batch of the update (steps major, then envs: the rollout's sample order)
    without a copy. `buffers[k]  # (T, agents, E, ·)` and `step(t)` are views of the same memory
    (a step's slot is strided over agents; the batched matmuls write straight into it). `valid`
    says whether the buffers hold the current rollout under the current parameters."""

    def __init__(self, n_agents: int, t_len: int, num_envs: int, hidden: int, out_dim: int):
        sizes = {"a1": hidden, "gh": 3 * hidden, "rz": 2 * hidden, "n": hidden, "h_new": hidden, "a2": hidden, "logits": out_dim}
        storage = {k: torch.zeros(n_agents, t_len, num_envs, f) for k, f in sizes.items()}
        self.buffers = {k: st.transpose(0, 1) for k, st in storage.items()}
        self.n_agents, self.t_len, self.num_envs, self.hidden = n_agents, t_len, num_envs, hidden
        self.valid = False  # set by the rollout that filled it; cleared by the update using it
        self._steps = [{k: b[t] for k, b in self.buffers.items()} for t in range(t_len)]
        b = t_len * num_envs
        self._flat = {k: st.view(n_agents, b, st.shape[-1]) for k, st in storage.items()}
        self._flat["gh"] = self._flat["gh"][..., 2 * hidden :]

    def step(self, t: int) -> dict[str, torch.Tensor]:
        return self._steps[t]

    def flat(self) -> dict[str, torch.Tensor]:
        """`(agents, T·E, ·)` views of the activations (`gh` reduced to its n-gate part), valid
        until the next rollout overwrites them."""
        return dict(self._flat)


def outputs_from_cache(net: CachedRecurrentMlp, x: torch.Tensor, h: torch.Tensor, cache: RecurrentCache) -> torch.Tensor:
    """Outputs  # (agents, T·E, out) of the cached rollout for a loss to backpropagate through.

    They are a leaf whose gradient hook runs `net.backward_cached` and accumulates the parameter
    gradients into `.grad`, as autograd through `net.forward` would (a hook, not an
    `autograd.Function`: that costs about 0.1 ms more per call here). x, h: the rollout's inputs
    and input hidden states (not differentiated). Use `loss.backward()`; a `torch.autograd.grad`
    over the parameters does not reach them.
    """
    flat = cache.flat()
    logits = flat["logits"]
    if logits.data_ptr() == cache.buffers["logits"].data_ptr():  # a view (T = 1 or one agent)
        logits = logits.clone()
    logits.requires_grad_()
    params = list(net.parameters())

    def hook(d_out: torch.Tensor) -> None:
        for p, g in zip(params, net.backward_cached(x, h, flat, d_out.contiguous()), strict=True):
            if p.grad is None:
                p.grad = g
            else:
                p.grad.add_(g)

    logits.register_hook(hook)
    return logits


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
        return self.fc3.forward(torch.relu(self.fc2.forward(torch.relu(self.fc1.forward(x))))).squeeze(-1)

    def forward_cached(self, x: torch.Tensor) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """`forward` without autograd (same ops, bit-identical values), also returning the hidden
        activations `backward_cached` needs."""
        with torch.no_grad():
            a1 = torch.baddbmm(self.fc1.bias, x, self.fc1.weight).relu_()
            a2 = torch.baddbmm(self.fc2.bias, a1, self.fc2.weight).relu_()
            return torch.baddbmm(self.fc3.bias, a2, self.fc3.weight).squeeze(-1), (a1, a2)

    def backward_cached(
        self, x: torch.Tensor, acts: tuple[torch.Tensor, torch.Tensor], d_values: torch.Tensor, out: list[torch.Tensor]
    ) -> list[torch.Tensor]:
        """Gradients of `Σ d_values · values` w.r.t. the parameters (`parameters()` order),
        written into `out`, from `forward_cached`'s activations: the ops autograd runs through
        `forward` (no gradient w.r.t. `x`). Tested equal to autograd."""
        a1, a2 = acts
        o_w1, o_b1, o_w2, o_b2, o_w3, o_b3 = out
        with torch.no_grad():
            d3 = d_values.unsqueeze(-1)  # (agents, B, 1)
            torch.bmm(a2.mT, d3, out=o_w3)
            torch.sum(d3, 1, keepdim=True, out=o_b3)
            d2 = _relu_backward(torch.bmm(d3, self.fc3.weight.mT), a2)
            torch.bmm(a1.mT, d2, out=o_w2)
            torch.sum(d2, 1, keepdim=True, out=o_b2)
            d1 = _relu_backward(torch.bmm(d2, self.fc2.weight.mT), a1)
            torch.bmm(x.mT, d1, out=o_w1)
            torch.sum(d1, 1, keepdim=True, out=o_b1)
        return out


class VaeEncoders(CachedRecurrentMlp):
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
        out, h_new = self.forward_packed(x, h)
        mu, logvar = out.chunk(2, dim=-1)
        return mu, logvar, h_new

    def forward_packed(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Like `forward`, returning `[μ, log σ²]  # (n, batch, 2d)` as one tensor (what the
        policies and critics receive), new h."""
        h_new = self.gru.forward(torch.relu(self.input_fc.forward(x)), h)
        return self.output_fc2.forward(torch.relu(self.output_fc1.forward(h_new))), h_new


class TaskDecoder(nn.Module):
    """Predicts the joint next observation and every agent's reward from a task-embedding
    sample, the joint observation and the joint one-hot actions: FC64 → FC64 → FC(D + N)."""

    def __init__(self, latent_dim: int, joint_obs_dim: int, joint_act_dim: int, n_agents: int, hidden: int = 64):
        super().__init__()
        self.joint_obs_dim, self.latent_dim = joint_obs_dim, latent_dim
        self.net = mlp([latent_dim + joint_obs_dim + joint_act_dim, hidden, hidden, joint_obs_dim + n_agents])

    def forward(self, z: torch.Tensor, joint_obs: torch.Tensor, joint_act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """z  # (..., M, d) samples; joint_obs  # (M, N·D), joint_act  # (M, N·K) (or with z's
        leading axes) → predicted next joint observation  # (..., M, N·D), rewards  # (..., M, N).

        The first layer is linear in `[z; o; a]`: `W [z; o; a] + b = W_z z + (W_c [o; a] + b)`.
        The second term is computed once per transition and shared by all its samples (one per
        agent in Ind/Mix-MATE): the same function as decoding `cat([z, o, a])` per sample.
        """
        out = self.predict(z, joint_obs, joint_act)
        pred_obs, pred_rew = out.split_with_sizes([self.joint_obs_dim, out.shape[-1] - self.joint_obs_dim], dim=-1)
        return pred_obs, pred_rew

    def predict(self, z: torch.Tensor, joint_obs: torch.Tensor, joint_act: torch.Tensor) -> torch.Tensor:
        """`forward` as one tensor `[next joint observation, rewards]  # (..., M, N·D + N)`."""
        first, second, out_layer = (cast(nn.Linear, self.net[i]) for i in (0, 2, 4))
        w_z, w_c = first.weight.split_with_sizes([self.latent_dim, first.in_features - self.latent_dim], dim=1)
        context = F.linear(torch.cat([joint_obs, joint_act], dim=-1), w_c, first.bias)
        hidden = torch.relu(second.forward(torch.relu(torch.matmul(z, w_z.t()) + context)))
        return out_layer.forward(hidden)

    def predict_cached(self, z: torch.Tensor, context_in: torch.Tensor) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """`predict` without autograd from `context_in = [joint_obs; joint_act]  # (M, ·)` (the same
        ops, bit-identical), also returning the hidden activations `backward_cached` needs."""
        first, second, out_layer = (cast(nn.Linear, self.net[i]) for i in (0, 2, 4))
        with torch.no_grad():
            w_z, w_c = first.weight.split_with_sizes([self.latent_dim, first.in_features - self.latent_dim], dim=1)
            context = F.linear(context_in, w_c, first.bias)
            a1 = (torch.matmul(z, w_z.t()) + context).relu_()
            a2 = F.linear(a1, second.weight, second.bias).relu_()
            return F.linear(a2, out_layer.weight, out_layer.bias), (a1, a2)

    def backward_cached(
        self,
        z: torch.Tensor,
        context_in: torch.Tensor,
        acts: tuple[torch.Tensor, torch.Tensor],
        d_pred: torch.Tensor,
        out: list[torch.Tensor],
    ) -> torch.Tensor:
        """Gradients of `Σ d_pred · predict(z, ·)`: the parameters' (`parameters()` order) are
        written into `out`; returns ∂/∂z  # like z. z  # (S, M, d) (S samples per transition),
        context_in  # (M, ·), acts from `predict_cached`. Tested equal to autograd."""
        first, second, out_layer = (cast(nn.Linear, self.net[i]) for i in (0, 2, 4))
        o_w1, o_b1, o_w2, o_b2, o_w3, o_b3 = out
        a1, a2 = acts
        d = self.latent_dim
        with torch.no_grad():
            dp = d_pred.reshape(-1, d_pred.shape[-1])
            torch.mm(dp.t(), a2.reshape(-1, a2.shape[-1]), out=o_w3)
            torch.sum(dp, 0, out=o_b3)
            d2 = _relu_backward(torch.matmul(d_pred, out_layer.weight), a2)
            d2f = d2.reshape(-1, d2.shape[-1])
            torch.mm(d2f.t(), a1.reshape(-1, a1.shape[-1]), out=o_w2)
            torch.sum(d2f, 0, out=o_b2)
            d1 = _relu_backward(torch.matmul(d2, second.weight), a1)  # (S, M, H): ∂/∂(W_z z + context)
            d_context = d1.sum(0)  # (M, H): the context is shared by the S samples
            torch.sum(d_context, 0, out=o_b1)
            torch.mm(d1.reshape(-1, d1.shape[-1]).t(), z.reshape(-1, d), out=o_w1[:, :d])
            torch.mm(d_context.t(), context_in, out=o_w1[:, d:])
            return torch.matmul(d1, first.weight[:, :d])


class MixingNetwork(nn.Module):
    """Mix-MATE mixture weights `w = softmax(f_m(o))` over agents from the joint observation:
    FC64+ReLU → FC(N) → softmax (the released code's shape, spec §3)."""

    def __init__(self, joint_obs_dim: int, n_agents: int, hidden: int = 64):
        super().__init__()
        self.net = mlp([joint_obs_dim, hidden, n_agents])

    def forward(self, joint_obs: torch.Tensor) -> torch.Tensor:
        first, out_layer = cast(nn.Linear, self.net[0]), cast(nn.Linear, self.net[2])
        return torch.softmax(out_layer.forward(torch.relu(first.forward(joint_obs))), dim=-1)

    def forward_cached(self, joint_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """`forward` without autograd (bit-identical) → weights  # (M, N), hidden activation."""
        first, out_layer = cast(nn.Linear, self.net[0]), cast(nn.Linear, self.net[2])
        with torch.no_grad():
            a1 = F.linear(joint_obs, first.weight, first.bias).relu_()
            return torch.softmax(F.linear(a1, out_layer.weight, out_layer.bias), dim=-1), a1

    def backward_cached(
        self, joint_obs: torch.Tensor, a1: torch.Tensor, w: torch.Tensor, d_w: torch.Tensor, out: list[torch.Tensor]
    ) -> None:
        """Gradients of `Σ d_w · w` w.r.t. the parameters (`parameters()` order), written into
        `out`, from `forward_cached`'s outputs. Tested equal to autograd."""
        out_layer = cast(nn.Linear, self.net[2])
        o_w1, o_b1, o_w2, o_b2 = out
        with torch.no_grad():
            d_logits = (d_w - (d_w * w).sum(-1, keepdim=True)).mul_(w)  # through the softmax
            torch.mm(d_logits.t(), a1, out=o_w2)
            torch.sum(d_logits, 0, out=o_b2)
            d1 = _relu_backward(torch.mm(d_logits, out_layer.weight), a1)
            torch.mm(d1.t(), joint_obs, out=o_w1)
            torch.sum(d1, 0, out=o_b1)


def make_adam(params: list[nn.Parameter], lr: float, eps: float) -> torch.optim.Adam:
    """Adam with the fused CPU kernel where this torch has one (one pass over each tensor
    instead of about ten `foreach` passes; identical update rule), else the `foreach` version."""
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, eps=eps, foreach=True)


def adam_step(optimiser: torch.optim.Optimizer) -> None:
    """`optimiser.step()` for a fused single-group Adam, calling the fused kernel directly.

    `torch.optim.Adam.step` spends about 0.25 ms per call in Python bookkeeping here, as long as
    the kernel itself on these networks. This does the same update (step counters, then one
    fused kernel call over the parameters that have gradients) and falls back to `step()` for
    anything else (first step, other settings, a torch without the kernel).
    """
    group = optimiser.param_groups[0]
    fast = isinstance(optimiser, torch.optim.Adam) and len(optimiser.param_groups) == 1 and bool(group.get("fused"))
    fast = fast and not (group["amsgrad"] or group["maximize"] or group["capturable"] or group["differentiable"])
    params = [p for p in group["params"] if p.grad is not None] if fast else []
    if _FUSED_ADAM is None or not params or isinstance(group["lr"], torch.Tensor):
        optimiser.step()
        return
    # the state tensors of these parameters, looked up once per optimiser state (dict lookups
    # keyed by tensors cost about a microsecond each); `load_state_dict` replaces the state dict
    key = (len(optimiser.state), [id(p) for p in params])
    cached = optimiser.__dict__.get("_fused_state_cache")
    if cached is None or cached[0] is not optimiser.state or cached[1] != key:
        if any(not optimiser.state.get(p) for p in params):
            optimiser.step()
            return
        states = [optimiser.state[p] for p in params]
        cached = (
            optimiser.state,
            key,
            [st["exp_avg"] for st in states],
            [st["exp_avg_sq"] for st in states],
            [st["step"] for st in states],
        )
        optimiser.__dict__["_fused_state_cache"] = cached
    _, _, exp_avgs, exp_avg_sqs, steps = cached
    torch._foreach_add_(steps, 1)
    beta1, beta2 = group["betas"]
    _FUSED_ADAM(
        params,
        [p.grad for p in params],
        exp_avgs,
        exp_avg_sqs,
        [],
        steps,
        lr=group["lr"],
        beta1=beta1,
        beta2=beta2,
        weight_decay=group["weight_decay"],
        eps=group["eps"],
        amsgrad=False,
        maximize=False,
    )


_FUSED_ADAM = getattr(torch, "_fused_adam_", None)


def clip_grad_norm(params: list[nn.Parameter], max_norm: float) -> torch.Tensor:
    """`nn.utils.clip_grad_norm_(params, max_norm)` (2-norm over all gradients, coefficient
    `max_norm / (norm + 1e-6)` clamped at 1) in four tensor ops, without its per-call
    grouping of tensors by device and dtype. Returns the total norm before clipping."""
    grads = [p.grad for p in params if p.grad is not None]
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    torch._foreach_mul_(grads, (max_norm / (total + 1e-6)).clamp_(max=1.0))
    return total


def clip_grad_flat(grad: torch.Tensor, max_norm: float) -> torch.Tensor:
    """`clip_grad_norm` for gradients that are views of one flat buffer `grad`: the same
    coefficient from the buffer's 2-norm (equal to the per-tensor form up to rounding), in
    two ops. Returns the total norm before clipping."""
    total = torch.linalg.vector_norm(grad)
    grad.mul_((max_norm / (total + 1e-6)).clamp_(max=1.0))
    return total


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """`θ' ← (1 − τ) θ' + τ θ` for every parameter pair."""
    lerp_params(list(target.parameters()), list(source.parameters()), tau)


def lerp_params(target: list[nn.Parameter], source: list[nn.Parameter], tau: float) -> None:
    """`soft_update` on parameter lists built once by the caller."""
    with torch.no_grad():
        torch._foreach_lerp_(target, source, tau)
