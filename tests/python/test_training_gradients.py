"""The hand-written gradients of the training updates against autograd.

The training loop computes every gradient without autograd (`maa2c_gradients`,
`TaskEmbedding.gradients` and the networks' `backward_cached`); the autograd forms
(`maa2c_loss(...).backward()`, `TaskEmbedding.loss(...).backward()`) are the reference here.
Computed in float64 so that the comparison is tight.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402
import torch  # noqa: E402

from mate.config import Maa2cConfig, MateConfig, make_profile  # noqa: E402
from mate.embeddings import make_mate  # noqa: E402
from mate.maa2c import Maa2c, Rollout, a2c_loss_and_grads, a2c_losses, maa2c_gradients, maa2c_loss  # noqa: E402
from mate.networks import Critics, MixingNetwork, TaskDecoder, clip_grad_flat  # noqa: E402

torch.set_num_threads(1)
N, D, K, E, T = 3, 7, 5, 4, 5


@pytest.fixture
def float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def _close(a, b, tol=1e-10):
    assert a.shape == b.shape
    assert torch.allclose(a, b, rtol=tol, atol=tol), (a - b).abs().max()


def test_critics_backward_equals_autograd(float64):
    torch.manual_seed(0)
    net = Critics(N, 11, hidden=16)
    x, d_v = torch.randn(N, 9, 11), torch.randn(N, 9)
    values, acts = net.forward_cached(x)
    assert torch.equal(values, net(x))
    out = [torch.empty_like(p) for p in net.parameters()]
    net.backward_cached(x, acts, d_v, out)
    ref = torch.autograd.grad((net(x) * d_v).sum(), list(net.parameters()))
    for a, b in zip(ref, out, strict=True):
        _close(a, b)
    # the critics' input is the joint observation expanded over agents (stride 0)
    joint = torch.randn(1, 9, 11).expand(N, 9, 11)
    net.backward_cached(joint, net.forward_cached(joint)[1], d_v, out)
    ref = torch.autograd.grad((net(joint) * d_v).sum(), list(net.parameters()))
    for a, b in zip(ref, out, strict=True):
        _close(a, b)


@pytest.mark.parametrize("samples", [1, 3])
def test_decoder_backward_equals_autograd(float64, samples):
    torch.manual_seed(0)
    dec = TaskDecoder(3, 12, 10, 2, hidden=16)
    z = torch.randn(samples, 7, 3, requires_grad=True)
    ctx = torch.randn(7, 22)
    pred, acts = dec.predict_cached(z, ctx)
    assert torch.equal(pred, dec.predict(z, ctx[:, :12], ctx[:, 12:]))
    d_pred = torch.randn_like(pred)
    out = [torch.empty_like(p) for p in dec.parameters()]
    d_z = dec.backward_cached(z, ctx, acts, d_pred, out)
    ref = torch.autograd.grad((dec.predict(z, ctx[:, :12], ctx[:, 12:]) * d_pred).sum(), [z, *dec.parameters()])
    _close(ref[0], d_z)
    for a, b in zip(ref[1:], out, strict=True):
        _close(a, b)


def test_mixer_backward_equals_autograd(float64):
    torch.manual_seed(0)
    mix = MixingNetwork(12, 3, hidden=16)
    obs, d_w = torch.randn(7, 12), torch.randn(7, 3)
    w, a1 = mix.forward_cached(obs)
    assert torch.equal(w, mix(obs))
    out = [torch.empty_like(p) for p in mix.parameters()]
    mix.backward_cached(obs, a1, w, d_w, out)
    for a, b in zip(torch.autograd.grad((mix(obs) * d_w).sum(), list(mix.parameters())), out, strict=True):
        _close(a, b)


def test_a2c_loss_and_grads_equal_autograd(float64):
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(N, 20, K, generator=g, requires_grad=True)
    values = torch.randn(N, 20, generator=g, requires_grad=True)
    actions, returns = torch.randint(0, K, (N, 20), generator=g), torch.randn(N, 20, generator=g)
    ref, ref_parts = a2c_losses(logits, actions, values, returns, 0.5, 0.01)
    total, d_logits, d_values, parts = a2c_loss_and_grads(logits.detach(), actions, values.detach(), returns, 0.5, 0.01)
    _close(ref, total)
    g_logits, g_values = torch.autograd.grad(ref, (logits, values))
    _close(g_logits, d_logits)
    _close(g_values, d_values)
    for key, value in parts().items():
        _close(ref_parts[key], value)


def _maa2c_batch(agent, emb_dim, seed=1, truncate=False):
    b = Rollout.allocate(T, E, N, D, emb_dim, agent.cfg.actor_hidden, 0, 0, n_actions=K)
    g = torch.Generator().manual_seed(seed)
    b.obs.copy_(torch.rand(T + 1, E, N, D, generator=g))
    b.next_obs.copy_(torch.rand(T, E, N, D, generator=g))
    b.emb.copy_(torch.randn(T, E, N, emb_dim, generator=g))
    b.final_emb.copy_(torch.randn(T, E, N, emb_dim, generator=g))
    b.rewards.copy_(torch.rand(T, E, N, generator=g))
    b.terminated[2, 1] = True
    if truncate:
        b.truncated[3, 2] = True
    h = torch.randn(N, E, agent.cfg.actor_hidden, generator=g)
    with torch.inference_mode():
        for step in range(T):
            b.actor_hidden[step].copy_(h)
            logits, h = agent.actors.forward_cached(agent.actor_inputs(b.obs[step], b.emb[step]), h, b.actor_cache.step(step))
            b.actions[step].copy_(logits.argmax(-1).t())
            h = h.clone()
    b.actor_cache.valid = True
    return b


@pytest.mark.parametrize(("profile", "emb_dim", "truncate"), [("paper", 0, False), ("paper", 6, True), ("reference", 6, False)])
def test_maa2c_gradients_equal_autograd(float64, profile, emb_dim, truncate):
    """The update's hand-written gradients (critics, loss and actors, no autograd) equal
    autograd through a fresh forward of `maa2c_loss`; the loss and its parts too."""
    torch.manual_seed(0)
    agent = Maa2c(N, D, K, emb_dim, Maa2cConfig(num_envs=E, actor_hidden=16, critic_hidden=16), make_profile(profile))
    b = _maa2c_batch(agent, emb_dim, truncate=truncate)
    boot, prev = b.emb[-1], torch.tensor([True, False, False, True])
    params = agent._params
    ref, ref_parts = maa2c_loss(agent, b, boot, prev)
    agent.zero_grad_fast()
    ref.backward()
    ref_grads = [p.grad.clone() for p in params]
    agent._grad_flat.fill_(float("nan"))  # every gradient is written, none accumulated
    total, parts = maa2c_gradients(agent, b, boot, prev)
    _close(ref.detach(), total)
    for a, p in zip(ref_grads, params, strict=True):
        _close(a, p.grad)
    for key, value in parts().items():
        _close(ref_parts[key].detach(), value)
    assert all(p.grad.data_ptr() == g.data_ptr() for p, g in zip(params, agent._actor_grads + agent._critic_grads, strict=True))


def test_maa2c_gradients_stop_on_a_non_finite_loss():
    from mate.maa2c import NonFiniteLossError

    torch.manual_seed(0)
    agent = Maa2c(N, D, K, 0, Maa2cConfig(num_envs=E, actor_hidden=16, critic_hidden=16), make_profile("paper"))
    b = _maa2c_batch(agent, 0)
    b.rewards[1, 1, 1] = float("nan")
    with pytest.raises(NonFiniteLossError):
        maa2c_gradients(agent, b, b.emb[-1], torch.zeros(E, dtype=torch.bool))


def test_clip_grad_flat_equals_torch():
    torch.manual_seed(0)
    for scale in (10.0, 1e-3):
        flat = torch.randn(60) * scale
        views = [torch.nn.Parameter(torch.zeros(3, 4)) for _ in range(5)]
        for i, p in enumerate(views):
            p.grad = flat[12 * i : 12 * (i + 1)].clone().view(3, 4)
        ref = torch.nn.utils.clip_grad_norm_(views, 0.5)
        got = clip_grad_flat(flat, 0.5)
        assert torch.allclose(ref, got, rtol=1e-6)
        assert torch.allclose(torch.cat([p.grad.flatten() for p in views]), flat, rtol=1e-6, atol=1e-9)


def _mate_batch(mate, seed=0):
    g = torch.Generator().manual_seed(seed)
    m = 13
    obs, next_obs = torch.rand(m, N, D, generator=g), torch.rand(m, N, D, generator=g)
    actions, rewards = torch.randint(0, K, (m, N), generator=g), torch.rand(m, N, generator=g)
    hidden = torch.randn(mate.n_encoders, m, mate.cfg.encoder_hidden, generator=g)
    return obs, actions, rewards, next_obs, hidden


@pytest.mark.parametrize("variant", ["ind-mate", "cen-mate", "mix-mate"])
@pytest.mark.parametrize("overrides", [{}, {"mixer_training": "none", "kl_reduction": "sum"}])
def test_mate_gradients_equal_autograd(float64, variant, overrides):
    """`TaskEmbedding.gradients` (encoders, reparameterisation, KL, decoder and, for Mix-MATE,
    the mixture weights, all by hand) equals autograd through `TaskEmbedding.loss` with the same
    random draws: loss, metrics and every parameter's gradient (None for the mixer when the
    mixture is sampled, as with autograd)."""
    torch.manual_seed(0)
    mate = make_mate(
        variant, N, D, K, MateConfig(encoder_hidden=16, decoder_hidden=16, mixer_hidden=16), make_profile("paper", **overrides)
    )
    batch = _mate_batch(mate)
    torch.manual_seed(5)
    ref, ref_metrics = mate.loss(*batch)
    mate.zero_grad(set_to_none=True)
    ref.backward()
    ref_grads = [None if p.grad is None else p.grad.clone() for p in mate.parameters()]
    torch.manual_seed(5)
    total, metrics = mate.gradients(*batch)
    assert mate._grad_flat is not None
    _close(ref.detach(), total)
    for key, value in ref_metrics.items():
        _close(value.detach(), metrics[key])
    for a, p in zip(ref_grads, mate.parameters(), strict=True):
        if a is None:
            assert p.grad is None
        else:
            _close(a, p.grad)
    after_grads = torch.randn(())
    torch.manual_seed(5)
    mate.loss(*batch)
    assert torch.equal(torch.randn(()), after_grads)  # the same number of random draws


def test_mate_gradients_stop_on_a_non_finite_loss():
    torch.manual_seed(0)
    mate = make_mate("ind-mate", N, D, K, MateConfig(encoder_hidden=16), make_profile("paper"))
    obs, actions, rewards, next_obs, hidden = _mate_batch(mate)
    next_obs[0, 0, 0] = float("inf")
    with pytest.raises(FloatingPointError):
        mate.gradients(obs, actions, rewards, next_obs, hidden)
