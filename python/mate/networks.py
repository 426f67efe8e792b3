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

    def forward_cached(self, x: torch.Tensor, h: torch.Tensor, slot: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """`forward` under no_grad/inference mode, writing the activations the backward needs
        into `slot` (one step of a `RecurrentCache`, see `RecurrentCache.step`). The same ops as
        `forward` (the outputs are bit-identical); returns views of the cache: logits, new h."""
        hsz = self.gru._gate_sizes
        a1 = torch.baddbmm(self.input_fc.bias, x, self.input_fc.weight, out=slot["a1"]).relu_()
        gi_rz, gi_n = torch.baddbmm(self.gru.bias_ih, a1, self.gru.weight_ih).split_with_sizes(hsz, dim=-1)
        gh_rz, gh_n = torch.baddbmm(self.gru.bias_hh, h, self.gru.weight_hh, out=slot["gh"]).split_with_sizes(hsz, dim=-1)
        rz = torch.add(gi_rz, gh_rz, out=slot["rz"]).sigmoid_()
        r, z = rz.chunk(2, dim=-1)
        n = torch.addcmul(gi_n, r, gh_n, out=slot["n"]).tanh_()
        h_new = torch.addcmul(n, z, h - n, out=slot["h_new"])
        a2 = torch.baddbmm(self.output_fc1.bias, h_new, self.output_fc1.weight, out=slot["a2"]).relu_()
        logits = torch.baddbmm(self.output_fc2.bias, a2, self.output_fc2.weight, out=slot["logits"])
        return logits, h_new

    def backward_cached(
        self, x: torch.Tensor, h: torch.Tensor, cache: dict[str, torch.Tensor], d_logits: torch.Tensor
    ) -> list[torch.Tensor]:
        """Gradients of `Σ d_logits · logits` w.r.t. the parameters (in `parameters()` order) from
        the activations `forward_cached` stored; x, h  # (agents, B, ·) the inputs of those steps.

        The hand-written backward of `forward` (the GRU as `h' = n + z (h − n)`,
        `n = tanh(gi_n + r gh_n)`, `(r, z) = σ(gi_rz + gh_rz)`); with the forward already done at
        acting time, the update evaluates no forward. Tested equal to autograd."""
        hs = self.hidden
        a1, gh_n, rz, n, h_new, a2 = (cache[k] for k in ("a1", "gh", "rz", "n", "h_new", "a2"))
        if gh_n.shape[-1] != hs:  # the full (r, z, n) hidden-side pre-activations
            gh_n = gh_n[..., 2 * hs :]
        r, z = rz.chunk(2, dim=-1)
        w_ih, w3, w4 = self.gru.weight_ih, self.output_fc1.weight, self.output_fc2.weight
        with torch.no_grad():
            g_w4, g_b4 = torch.bmm(a2.mT, d_logits), d_logits.sum(1, keepdim=True)
            d_a2 = _relu_backward(torch.bmm(d_logits, w4.mT), a2)
            g_w3, g_b3 = torch.bmm(h_new.mT, d_a2), d_a2.sum(1, keepdim=True)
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
            g_wih, g_bih = torch.bmm(a1.mT, d_gi), d_gi.sum(1, keepdim=True)
            g_whh, g_bhh = torch.bmm(h.mT, d_gh), d_gh.sum(1, keepdim=True)
            d_a1 = _relu_backward(torch.bmm(d_gi, w_ih.mT), a1)
            g_w1, g_b1 = torch.bmm(x.mT, d_a1), d_a1.sum(1, keepdim=True)
        return [g_w1, g_b1, g_wih, g_whh, g_bih, g_bhh, g_w3, g_b3, g_w4, g_b4]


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

    Buffers are `(T, agents, E, ·)`, so each step writes one contiguous block (the batched
    matmuls write straight into it); `flat()` gathers the `(agents, T·E, ·)` batch of the update
    (steps major, then envs: the rollout's sample order), one copy per activation. `valid` says
    whether the buffers hold the current rollout under the current parameters."""

    def __init__(self, n_agents: int, t_len: int, num_envs: int, hidden: int, out_dim: int):
        sizes = {"a1": hidden, "gh": 3 * hidden, "rz": 2 * hidden, "n": hidden, "h_new": hidden, "a2": hidden, "logits": out_dim}
        self.buffers = {k: torch.zeros(t_len, n_agents, num_envs, f) for k, f in sizes.items()}
        self.n_agents, self.t_len, self.num_envs, self.hidden = n_agents, t_len, num_envs, hidden
        self.valid = False  # set by the rollout that filled it; cleared by the update using it
        self._steps = [{k: b[t] for k, b in self.buffers.items()} for t in range(t_len)]

    def step(self, t: int) -> dict[str, torch.Tensor]:
        return self._steps[t]

    def flat(self) -> dict[str, torch.Tensor]:
        """`(agents, T·E, ·)` copies of the activations (`gh` reduced to its n-gate part)."""
        n, b = self.n_agents, self.t_len * self.num_envs
        out = {}
        for k, buf in self.buffers.items():
            if k == "gh":
                buf = buf[..., 2 * self.hidden :]
            out[k] = buf.transpose(0, 1).reshape(n, b, buf.shape[-1])
        return out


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


class MixingNetwork(nn.Module):
    """Mix-MATE mixture weights `w = softmax(f_m(o))` over agents from the joint observation:
    FC64+ReLU → FC(N) → softmax (the released code's shape, spec §3)."""

    def __init__(self, joint_obs_dim: int, n_agents: int, hidden: int = 64):
        super().__init__()
        self.net = mlp([joint_obs_dim, hidden, n_agents])

    def forward(self, joint_obs: torch.Tensor) -> torch.Tensor:
        first, out_layer = cast(nn.Linear, self.net[0]), cast(nn.Linear, self.net[2])
        return torch.softmax(out_layer.forward(torch.relu(first.forward(joint_obs))), dim=-1)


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
    if _FUSED_ADAM is None or not params or any(not optimiser.state.get(p) for p in params) or isinstance(group["lr"], torch.Tensor):
        optimiser.step()
        return
    states = [optimiser.state[p] for p in params]
    steps = [st["step"] for st in states]
    torch._foreach_add_(steps, 1)
    beta1, beta2 = group["betas"]
    _FUSED_ADAM(
        params,
        [p.grad for p in params],
        [st["exp_avg"] for st in states],
        [st["exp_avg_sq"] for st in states],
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


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """`θ' ← (1 − τ) θ' + τ θ` for every parameter pair."""
    lerp_params(list(target.parameters()), list(source.parameters()), tau)


def lerp_params(target: list[nn.Parameter], source: list[nn.Parameter], tau: float) -> None:
    """`soft_update` on parameter lists built once by the caller."""
    with torch.no_grad():
        torch._foreach_lerp_(target, source, tau)
