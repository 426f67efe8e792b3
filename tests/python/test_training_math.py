"""The training maths against hand-computed values."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402
import torch  # noqa: E402

from mate.config import TrainingError, find_row, make_config, make_profile, parse_steps  # noqa: E402
from mate.embeddings import gaussian_kl, reduce_kl, sample_mixture_component  # noqa: E402
from mate.maa2c import a2c_losses, n_step_returns, standardise_rewards  # noqa: E402
from mate.networks import Critics, StackedGRUCell, StackedLinear, soft_update  # noqa: E402

torch.set_num_threads(1)


def _returns(rewards, term, trunc, boot, **kw):
    r = torch.tensor(rewards, dtype=torch.float32).reshape(-1, 1, 1)
    te = torch.tensor(term).reshape(-1, 1)
    tr = torch.tensor(trunc).reshape(-1, 1)
    if kw.get("truncation_values") is not None:
        kw["truncation_values"] = torch.tensor(kw["truncation_values"], dtype=torch.float32).reshape(-1, 1, 1)
    if kw.get("prev_done") is not None:
        kw["prev_done"] = torch.tensor([kw["prev_done"]])
    out = n_step_returns(r, te, tr, torch.tensor([[boot]], dtype=torch.float32), 0.5, **kw)
    return out.flatten().tolist()


F3 = [False, False, False]


def test_returns_no_done_bootstrap_across_batch_boundary():
    # R2 = 3 + .5*10 = 8, R1 = 2 + .5*8 = 6, R0 = 1 + .5*6 = 4
    assert _returns([1, 2, 3], F3, F3, 10.0) == [4.0, 6.0, 8.0]


def test_returns_termination_cuts_with_own_done_flag():
    # done at t=1: R1 = 2 (no tail), R0 = 1 + .5*2 = 2; R2 bootstraps
    assert _returns([1, 2, 3], [False, True, False], F3, 10.0) == [2.0, 2.0, 8.0]


def test_returns_termination_at_last_step_does_not_bootstrap():
    assert _returns([1, 2, 3], [False, False, True], F3, 10.0) == [2.75, 3.5, 3.0]


def test_returns_truncation_bootstraps_from_final_obs_value():
    # truncated at t=1 with V(final_obs)=4: R1 = 2 + .5*4 = 4, R0 = 1 + .5*4 = 3
    got = _returns([1, 2, 3], F3, [False, True, False], 10.0, truncation_values=[0.0, 4.0, 0.0])
    assert got == [3.0, 4.0, 8.0]
    # without truncation values, truncation is terminal
    assert _returns([1, 2, 3], F3, [False, True, False], 10.0) == [2.0, 2.0, 8.0]
    # terminated and truncated on the same step: termination wins
    got = _returns([1, 2, 3], [False, True, False], [False, True, False], 10.0, truncation_values=[0.0, 4.0, 0.0])
    assert got == [2.0, 2.0, 8.0]


def test_returns_reference_mask_offset():
    # released code: R_t = r_t + γ m_t R_{t+1}, m_t = 1 - done_{t-1}
    # done at t=1, prev_done False: m = [1, 1, 0]: R2 = 3, R1 = 2 + .5*3 = 3.5, R0 = 1 + .5*3.5
    got = _returns([1, 2, 3], [False, True, False], F3, 10.0, mask_offset=0, prev_done=False)
    assert got == [2.75, 3.5, 3.0]
    # first update (prev_done True): the first step is cut
    got = _returns([1, 2, 3], F3, F3, 10.0, mask_offset=0, prev_done=True)
    assert got == [1.0, 6.0, 8.0]
    # an episode ending at the last step still bootstraps from the reset observation
    got = _returns([1, 2, 3], [False, False, True], F3, 10.0, mask_offset=0, prev_done=False)
    assert got == [4.0, 6.0, 8.0]


def test_returns_multi_env_agents_independent():
    rewards = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[1.0, 1.0], [1.0, 1.0]]])  # (T=2, E=2, N=2)
    term = torch.tensor([[True, False], [False, False]])
    trunc = torch.zeros(2, 2, dtype=torch.bool)
    boot = torch.tensor([[2.0, 4.0], [6.0, 8.0]])
    out = n_step_returns(rewards, term, trunc, boot, 0.5)
    # env 0: R1 = 1 + .5*[2,4] = [2,3]; R0 = [1,0] (terminated)
    # env 1: R1 = 1 + .5*[6,8] = [4,5]; R0 = [0,1] + .5*[4,5] = [2, 3.5]
    assert out[:, 0].tolist() == [[1.0, 0.0], [2.0, 3.0]]
    assert out[:, 1].tolist() == [[2.0, 3.5], [4.0, 5.0]]


def test_reward_standardisation_single_reward():
    r = torch.zeros(5, 10, 2)
    r[2, 3, 0] = 1.0
    s = standardise_rewards(r)
    assert s[2, 3, 0].item() == pytest.approx(6.93, abs=0.01)
    assert s[0, 0, 0].item() == pytest.approx(-0.1414, abs=1e-3)
    assert torch.all(s[..., 1] == 0)  # all-zero agent stays zero
    flat = s[..., 0].flatten()
    assert flat.mean().abs().item() < 1e-6
    assert flat.std().item() == pytest.approx(1.0, abs=1e-3)


def test_a2c_loss_reductions():
    logits = torch.zeros(2, 4, 3)  # uniform policy: log π = -log 3, entropy = log 3
    actions = torch.zeros(2, 4, dtype=torch.long)
    values = torch.zeros(2, 4, requires_grad=True)
    returns = torch.tensor([[1.0, 1.0, 1.0, 1.0], [2.0, 0.0, 2.0, 0.0]])
    loss, parts = a2c_losses(logits, actions, values, returns, value_coef=0.5, entropy_coef=0.01)
    log3 = torch.log(torch.tensor(3.0)).item()
    assert parts["value_loss"].tolist() == pytest.approx([1.0, 2.0])
    assert parts["actor_loss"].tolist() == pytest.approx([log3, log3])  # -mean(A * -log3), mean A = 1
    assert parts["entropy"].tolist() == pytest.approx([log3, log3])
    expected = sum(log3 + 0.5 * v - 0.01 * log3 for v in (1.0, 2.0))
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    # d value_loss/dV = -2A/B * value_coef ; actor term has no gradient into V
    assert values.grad[0].tolist() == pytest.approx([-0.25] * 4)


def test_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mu = torch.randn(3, 7, 4, generator=g)
    logvar = torch.randn(3, 7, 4, generator=g)
    q = torch.distributions.Normal(mu, torch.exp(0.5 * logvar))
    p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
    ref = torch.distributions.kl_divergence(q, p).sum(-1)  # (enc, samples)
    kl = gaussian_kl(mu, logvar)
    assert torch.allclose(kl, ref, atol=1e-5)
    assert reduce_kl(kl, "sum").item() == pytest.approx(ref.sum().item(), rel=1e-5)
    assert reduce_kl(kl, "mean").item() == pytest.approx(ref.mean().item(), rel=1e-5)


def test_mixture_sampling_frequencies_match_weights():
    w = torch.tensor([0.2, 0.5, 0.3]).expand(60_000, 3)
    k = sample_mixture_component(w, torch.Generator().manual_seed(1))
    freq = torch.bincount(k, minlength=3).float() / k.numel()
    assert torch.allclose(freq, torch.tensor([0.2, 0.5, 0.3]), atol=0.01)


def test_soft_update():
    src, tgt = Critics(2, 3, 4), Critics(2, 3, 4)
    for p in src.parameters():
        torch.nn.init.constant_(p, 1.0)
    for p in tgt.parameters():
        torch.nn.init.constant_(p, 0.0)
    soft_update(tgt, src, 0.01)
    assert all(torch.allclose(p, torch.full_like(p, 0.01)) for p in tgt.parameters())
    soft_update(tgt, src, 0.01)
    assert all(torch.allclose(p, torch.full_like(p, 0.0199)) for p in tgt.parameters())


def test_stacked_layers_equal_independent_torch_layers():
    lin = StackedLinear(2, 3, 5)
    gru = StackedGRUCell(2, 3, 4)
    x = torch.randn(2, 6, 3)
    h = torch.randn(2, 6, 4)
    out = lin(x)
    gout = gru(x, h)
    for i in range(2):
        ref = torch.nn.Linear(3, 5)
        ref.weight.data = lin.weight[i].t().detach().clone()
        ref.bias.data = lin.bias[i, 0].detach().clone()
        assert torch.allclose(out[i], ref(x[i]), atol=1e-6)
        cell = torch.nn.GRUCell(3, 4)
        cell.weight_ih.data = gru.weight_ih[i].t().detach().clone()
        cell.weight_hh.data = gru.weight_hh[i].t().detach().clone()
        cell.bias_ih.data = gru.bias_ih[i, 0].detach().clone()
        cell.bias_hh.data = gru.bias_hh[i, 0].detach().clone()
        assert torch.allclose(gout[i], cell(x[i], h[i]), atol=1e-6)
    # orthogonal init with gain sqrt(2), zero bias
    w = lin.weight[0].t()  # (out=5, in=3): columns orthonormal * sqrt(2)
    assert torch.allclose(w.t() @ w, 2.0 * torch.eye(3), atol=1e-5)
    assert torch.all(lin.bias == 0)


def test_parse_steps_and_presets():
    assert parse_steps("5M") == 5_000_000
    assert parse_steps("100k") == 100_000
    assert parse_steps("2.5m") == 2_500_000
    assert parse_steps("1e6") == 1_000_000
    assert parse_steps(5000) == 5000
    for bad in ("five", "1.5", "-3", "10x"):
        with pytest.raises(TrainingError):
            parse_steps(bad)
    assert make_config("lbf-8x8-2p-2f").maa2c.lr == 3e-4
    assert make_config("rware-tiny-2ag").maa2c.lr == 5e-4
    ref = make_profile("reference")
    assert (ref.returns_mask_offset, ref.adam_eps, ref.kl_reduction, ref.mixer_training) == (0, 1e-8, "sum", "none")
    assert make_profile("reference", adam_eps=1e-3).adam_eps == 1e-3
    assert make_profile("paper").bootstrap_truncation is True
    with pytest.raises(TrainingError, match="valid profiles"):
        make_profile("fancy")
    with pytest.raises(TrainingError, match="valid algorithms"):
        make_config("lbf-8x8-2p-2f", "ppo")
    row = find_row("bpush-small-2ag/bpush-medium-2ag")
    assert row.n_train == 5_000_000 and row.n_test == 20_000_000
    assert row.test["fine-tune"].entropy_coef == 1e-4 and row.test["mix-mate"].entropy_coef == 0.01
    assert find_row("bpush-small-pen-2ag").test["scratch"].entropy_coef == 1e-4
    with pytest.raises(TrainingError, match="valid rows"):
        find_row("nope")


def test_gumbel_max_sampling_frequencies_match_the_policy():
    from mate.maa2c import gumbel_noise

    logits = torch.log(torch.tensor([0.1, 0.6, 0.3])).expand(60_000, 3)
    actions = (logits + gumbel_noise(logits.shape, torch.Generator().manual_seed(2))).argmax(-1)
    freq = torch.bincount(actions, minlength=3).float() / actions.numel()
    assert torch.allclose(freq, torch.tensor([0.1, 0.6, 0.3]), atol=0.01)
    assert torch.isfinite(gumbel_noise((1000,), torch.Generator().manual_seed(3))).all()


def test_direct_fused_adam_step_equals_torch_adam():
    import copy

    from mate.networks import RecurrentActors, adam_step, make_adam

    torch.manual_seed(0)
    a = RecurrentActors(2, 7, 5, hidden=16)
    b = copy.deepcopy(a)
    opt_a, opt_b = make_adam(list(a.parameters()), 1e-3, 1e-3), make_adam(list(b.parameters()), 1e-3, 1e-3)
    for step in range(4):
        x, h = torch.randn(2, 4, 7), torch.randn(2, 4, 16)
        for net, opt, do_step in ((a, opt_a, lambda o: o.step()), (b, opt_b, adam_step)):
            opt.zero_grad(set_to_none=True)
            logits, h_new = net(x, h)
            (logits.pow(2).sum() + h_new.sum() * (step == 2)).backward()
            if step == 1:  # a parameter without a gradient this step is left alone by both
                net.output_fc2.bias.grad = None
            do_step(opt)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(p, q)
        assert torch.equal(opt_a.state[p]["exp_avg_sq"], opt_b.state[q]["exp_avg_sq"])
        assert torch.equal(opt_a.state[p]["step"], opt_b.state[q]["step"])


def test_decoder_shares_the_transition_context_exactly():
    from mate.networks import TaskDecoder

    torch.manual_seed(0)
    dec = TaskDecoder(3, 12, 10, 2, hidden=16)
    z, jo, ja = torch.randn(2, 7, 3), torch.randn(7, 12), torch.randn(7, 10)
    pred_obs, pred_rew = dec(z, jo, ja)
    plain = dec.net(torch.cat([z, jo.expand(2, 7, 12), ja.expand(2, 7, 10)], dim=-1))  # decode cat([z, o, a])
    assert torch.allclose(torch.cat([pred_obs, pred_rew], dim=-1), plain, atol=1e-6)
    assert pred_obs.shape == (2, 7, 12) and pred_rew.shape == (2, 7, 2)


def test_clip_grad_norm_equals_torch():
    from mate.networks import clip_grad_norm

    for scale in (10.0, 1e-3):  # clipped and left alone
        torch.manual_seed(0)
        a = [torch.nn.Parameter(torch.randn(3, 4)) for _ in range(3)]
        b = [torch.nn.Parameter(p.detach().clone()) for p in a]
        for p, q in zip(a, b, strict=True):
            p.grad = torch.randn(3, 4) * scale
            q.grad = p.grad.clone()
        ref = torch.nn.utils.clip_grad_norm_(a, 0.5)
        got = clip_grad_norm(b, 0.5)
        assert torch.equal(ref, got)
        assert all(torch.equal(p.grad, q.grad) for p, q in zip(a, b, strict=True))


@pytest.mark.parametrize("entropy_coef", [0.01, 1e-4])
def test_fused_a2c_loss_equals_the_composed_formula(entropy_coef):
    """The closed-form-gradient loss used by the update equals `a2c_losses` and autograd
    through it: the total, every gradient, and the per-agent parts logged."""
    from mate.maa2c import a2c_loss_fused

    g = torch.Generator().manual_seed(0)
    n, b, k = 3, 50, 5
    logits = torch.randn(n, b, k, generator=g, dtype=torch.float64, requires_grad=True)
    values = torch.randn(n, b, generator=g, dtype=torch.float64, requires_grad=True)
    actions = torch.randint(0, k, (n, b), generator=g)
    returns = torch.randn(n, b, generator=g, dtype=torch.float64)
    ref, ref_parts = a2c_losses(logits, actions, values, returns, 0.5, entropy_coef)
    got, got_parts = a2c_loss_fused(logits, actions, values, returns, 0.5, entropy_coef)
    assert torch.allclose(got, ref, rtol=0, atol=1e-12)
    for a, c in zip(torch.autograd.grad(ref, (logits, values)), torch.autograd.grad(got, (logits, values)), strict=True):
        assert torch.allclose(a, c, rtol=0, atol=1e-12)
    parts = got_parts()
    assert set(parts) == set(ref_parts)
    for key, value in ref_parts.items():
        assert torch.allclose(parts[key], value, rtol=0, atol=1e-12)
    # float32, as in training: equal to rounding
    got32, _ = a2c_loss_fused(
        logits.detach().float().requires_grad_(), actions, values.detach().float(), returns.float(), 0.5, entropy_coef
    )
    assert abs(got32.item() - ref.item()) < 1e-5


@pytest.mark.parametrize("emb_dim", [0, 6])
def test_update_from_the_acting_cache_equals_recomputing_the_actors(emb_dim):
    """The update takes the actors' forward from the acting-time cache and backpropagates by hand
    (`RecurrentActors.backward_cached`): same loss and gradients as autograd through a fresh
    forward; the cached forward gives bit-identical logits and hidden states to `forward`."""
    from mate.config import Maa2cConfig
    from mate.maa2c import Maa2c, Rollout, maa2c_loss

    torch.manual_seed(0)
    n, d, k, e, t_len = 3, 7, 5, 4, 5
    agent = Maa2c(n, d, k, emb_dim, Maa2cConfig(num_envs=e), make_profile("paper"))
    b = Rollout.allocate(t_len, e, n, d, emb_dim, agent.cfg.actor_hidden, 0, 0, n_actions=k)
    g = torch.Generator().manual_seed(1)
    b.obs.copy_(torch.rand(t_len + 1, e, n, d, generator=g))
    b.emb.copy_(torch.randn(t_len, e, n, emb_dim, generator=g))
    b.rewards.copy_(torch.rand(t_len, e, n, generator=g))
    b.terminated[2, 1] = True
    h = torch.randn(n, e, agent.cfg.actor_hidden, generator=g)
    with torch.inference_mode():
        for step in range(t_len):
            b.actor_hidden[step].copy_(h)
            x = agent.actor_inputs(b.obs[step], b.emb[step])
            ref_logits, ref_h = agent.actors.forward(x, h)
            logits, h = agent.actors.forward_cached(x, h, b.actor_cache.step(step))
            assert torch.equal(logits, ref_logits) and torch.equal(h, ref_h)
            b.actions[step].copy_(logits.argmax(-1).t())
            h = h.clone()
    b.actor_cache.valid = True
    boot, prev = b.emb[-1], torch.zeros(e, dtype=torch.bool)
    params = list(agent.actors.parameters()) + list(agent.critics.parameters())

    def grads(loss):
        agent.zero_grad_fast()
        loss.backward()
        return [p.grad.clone() for p in params]

    ref, _ = maa2c_loss(agent, b, boot, prev)
    ref_grads = grads(ref)
    got, parts = maa2c_loss(agent, b, boot, prev, fused=True)
    got_grads = grads(got)
    assert torch.allclose(got, ref, rtol=1e-6, atol=1e-6)
    for a, c in zip(ref_grads, got_grads, strict=True):
        assert a.shape == c.shape
        assert torch.allclose(a, c, rtol=1e-4, atol=1e-6), (a - c).abs().max()
    assert set(parts()) == {"actor_loss", "value_loss", "entropy"}
