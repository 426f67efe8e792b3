"""The training maths against hand-computed values (float64 where the value is computed by hand).

These test the one definition of each loss and network in `mate.algo`; training differentiates
exactly these functions with autograd.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402
import torch  # noqa: E402

from mate.algo.maa2c import a2c_loss, gumbel_noise, n_step_returns, soft_update, standardise_rewards  # noqa: E402
from mate.algo.mate import gaussian_kl, make_mate, mate_loss, squared_errors  # noqa: E402
from mate.algo.networks import Critics, MixingNetwork, RecurrentMlp, StackedGRUCell, StackedLinear  # noqa: E402
from mate.config.profile import make_profile  # noqa: E402
from mate.config.registry import ALGORITHMS  # noqa: E402
from mate.config.steps import parse_steps  # noqa: E402
from mate.config.table1 import find_row  # noqa: E402
from mate.config.train import MateConfig, make_config  # noqa: E402
from mate.errors import TrainingError  # noqa: E402

torch.set_num_threads(1)
F64 = torch.float64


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


# ---------------------------------------------------------------------------------------------
# A2C


def test_a2c_loss_parts_by_hand():
    # one agent, two samples, two actions: π(·|s0) = [1/4, 3/4], π(·|s1) = [1/2, 1/2]
    logits = torch.tensor([[[0.0, math.log(3.0)], [0.0, 0.0]]], dtype=F64, requires_grad=True)
    actions = torch.tensor([[1, 0]])
    values = torch.tensor([[0.5, -1.0]], dtype=F64, requires_grad=True)
    returns = torch.tensor([[1.5, 1.0]], dtype=F64)  # advantages 1 and 2
    loss, parts = a2c_loss(logits, actions, values, returns, value_coef=0.5, entropy_coef=0.01)
    actor = -(1.0 * math.log(0.75) + 2.0 * math.log(0.5)) / 2
    value = (1.0**2 + 2.0**2) / 2
    entropy = (-(0.25 * math.log(0.25) + 0.75 * math.log(0.75)) + math.log(2.0)) / 2
    assert parts["actor_loss"].item() == pytest.approx(actor, abs=1e-12)
    assert parts["value_loss"].item() == pytest.approx(value, abs=1e-12)
    assert parts["entropy"].item() == pytest.approx(entropy, abs=1e-12)
    assert loss.item() == pytest.approx(actor + 0.5 * value - 0.01 * entropy, abs=1e-12)
    loss.backward()
    # value gradient: d/dV [c_v mean((R − V)²)] = −2 c_v (R − V) / B; the advantage is a constant
    assert values.grad[0].tolist() == pytest.approx([-0.5, -1.0], abs=1e-12)
    # policy gradient of the actor term: −A/B (onehot(a) − π) (entropy term checked apart below)
    logits2 = logits.detach().clone().requires_grad_(True)
    a2c_loss(logits2, actions, values.detach(), returns, value_coef=0.5, entropy_coef=0.0)[0].backward()
    expected = [[[-0.5 * (0 - 0.25), -0.5 * (1 - 0.75)], [-1.0 * (1 - 0.5), -1.0 * (0 - 0.5)]]]
    assert torch.allclose(logits2.grad, torch.tensor(expected, dtype=F64), atol=1e-12)


def test_a2c_loss_sums_agents_and_averages_samples():
    g = torch.Generator().manual_seed(0)
    logits, values, returns = (
        torch.randn(3, 5, 4, generator=g, dtype=F64),
        torch.randn(3, 5, generator=g, dtype=F64),
        torch.randn(3, 5, generator=g, dtype=F64),
    )
    actions = torch.randint(0, 4, (3, 5), generator=g)
    total, parts = a2c_loss(logits, actions, values, returns, 0.5, 0.01)
    per_agent = [a2c_loss(logits[i : i + 1], actions[i : i + 1], values[i : i + 1], returns[i : i + 1], 0.5, 0.01)[0] for i in range(3)]
    assert total.item() == pytest.approx(sum(p.item() for p in per_agent), abs=1e-12)
    assert parts["value_loss"].shape == (3,)


# ---------------------------------------------------------------------------------------------
# MATE


def test_kl_per_dimension_by_hand_and_against_torch_distributions():
    mu = torch.tensor([1.0, 0.0, 0.0], dtype=F64)
    logvar = torch.tensor([0.0, math.log(2.0), 0.0], dtype=F64)
    assert gaussian_kl(mu, logvar).tolist() == pytest.approx([0.5, 0.5 * (1.0 - math.log(2.0)), 0.0], abs=1e-12)
    g = torch.Generator().manual_seed(0)
    mu, logvar = torch.randn(3, 7, 4, generator=g, dtype=F64), torch.randn(3, 7, 4, generator=g, dtype=F64)
    q = torch.distributions.Normal(mu, torch.exp(0.5 * logvar))
    p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
    assert torch.allclose(gaussian_kl(mu, logvar), torch.distributions.kl_divergence(q, p), atol=1e-12)


def _eq3_example():
    # two transitions, N·D = 2 next-observation outputs and one reward output, one sample each
    pred = torch.tensor([[[1.0, 2.0, 3.0], [0.0, 1.0, 0.0]]], dtype=F64)  # (S=1, M=2, 3)
    target = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], dtype=F64)
    kl = torch.tensor([[0.2, 0.4]], dtype=F64)  # (encoders=1, M=2), summed over latent dims
    return pred, target, kl


def test_eq3_reconstruction_is_a_squared_norm_per_sample():
    pred, target, kl = _eq3_example()
    # sample 0: ‖ô − o'‖² = 1 + 4 = 5, (r̂ − r)² = 4; sample 1: 1 and 0 → means 3 and 2, KL mean 0.3
    total, parts = mate_loss(pred, target, kl, None, obs_dim=2, obs_coef=1.0, rew_coef=1.0, beta=0.1)
    assert parts["mate/obs_loss"].item() == pytest.approx(3.0, abs=1e-12)
    assert parts["mate/rew_loss"].item() == pytest.approx(2.0, abs=1e-12)
    assert parts["mate/kl_loss"].item() == pytest.approx(0.3, abs=1e-12)
    assert total.item() == pytest.approx(3.0 + 2.0 + 0.1 * 0.3, abs=1e-12)
    # coefficients scale their own terms
    total2, _ = mate_loss(pred, target, kl, None, obs_dim=2, obs_coef=2.0, rew_coef=0.5, beta=1.0)
    assert total2.item() == pytest.approx(6.0 + 1.0 + 0.3, abs=1e-12)


def test_released_reductions_mean_over_elements_and_kl_summed():
    pred, target, kl = _eq3_example()
    # per-element means: obs (1 + 4)/2 = 2.5 and 1/2 → 1.5; reward 4 and 0 → 2; KL summed 0.6
    total, parts = mate_loss(pred, target, kl, None, obs_dim=2, obs_coef=1.0, rew_coef=1.0, beta=0.1, recon_reduction="mean", kl_sum=True)
    assert (parts["mate/obs_loss"].item(), parts["mate/rew_loss"].item()) == pytest.approx((1.5, 2.0), abs=1e-12)
    assert parts["mate/kl_loss"].item() == pytest.approx(0.6, abs=1e-12)
    assert total.item() == pytest.approx(1.5 + 2.0 + 0.06, abs=1e-12)
    assert squared_errors(pred, target, "sum")[0].tolist() == [9.0, 1.0]


def test_mix_objective_is_the_weighted_sum_of_component_losses():
    # two components (agents), one transition; weights w = [0.25, 0.75]
    pred = torch.tensor([[[1.0, 0.0, 0.0]], [[0.0, 2.0, 1.0]]], dtype=F64)  # (S=2, M=1, 3)
    target = torch.zeros(1, 3, dtype=F64)
    kl = torch.tensor([[0.4], [0.8]], dtype=F64)  # per component
    w = torch.tensor([[0.25], [0.75]], dtype=F64)
    total, parts = mate_loss(pred, target, kl, w, obs_dim=2, obs_coef=1.0, rew_coef=1.0, beta=0.1, kl_weights=w)
    # Σ_k w_k [‖ô_k‖² + (r̂_k)² + β KL_k] = .25 (1 + 0 + .04) + .75 (4 + 1 + .08)
    assert total.item() == pytest.approx(0.25 * 1.04 + 0.75 * 5.08, abs=1e-12)
    assert parts["mate/kl_loss"].item() == pytest.approx(0.25 * 0.4 + 0.75 * 0.8, abs=1e-12)
    # per-agent KL (released): the plain mean of the components' KL
    _, parts = mate_loss(pred, target, kl, w, obs_dim=2, obs_coef=1.0, rew_coef=1.0, beta=0.1)
    assert parts["mate/kl_loss"].item() == pytest.approx(0.6, abs=1e-12)


def test_mix_mate_loss_is_the_paper_bound_computed_from_its_modules():
    """Mix-MATE's loss (paper profile) equals Σ_k w_k [c_o ‖ô_k − o'‖² + c_r ‖r̂_k − r‖² + β KL_k]
    computed step by step from its encoders, decoder and (single-layer) mixer."""
    from mate.algo.buffer import Rollout

    torch.manual_seed(0)
    n, d, k, t, e = 2, 3, 4, 3, 2
    mate = make_mate("mix-mate", n, d, k, MateConfig(), make_profile("paper")).double()
    assert sum(isinstance(m, torch.nn.Linear) for m in mate.mixer.modules()) == 1
    b = Rollout.allocate(t, e, n, d, mate.emb_dim, 8, n, mate.cfg.encoder_hidden)
    g = torch.Generator().manual_seed(1)
    for name in ("obs", "next_obs", "rewards", "encoder_hidden"):
        setattr(b, name, torch.rand(getattr(b, name).shape, generator=g, dtype=F64))
    b.actions.copy_(torch.randint(0, k, b.actions.shape, generator=g))
    b.prev_done.fill_(False)
    valid = torch.ones(t, e, dtype=torch.bool)
    torch.manual_seed(5)
    got, _ = mate.loss(b, valid)
    # by hand: unroll each encoder through the segment, sample, decode every component, weight
    torch.manual_seed(5)
    x = mate.encoder_inputs(b.obs[:-1], b.actions, b.rewards)
    h = b.encoder_hidden[:, 0]
    packed = []
    for s in range(t):
        out, h = mate.encoders.forward_packed(x[:, s], h)
        packed.append(out)
    packed = torch.stack(packed, 1).flatten(1, 2)  # (N, M, 2d)
    mu, logvar = packed.chunk(2, -1)
    z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
    m = t * e
    obs, acts = b.obs[:-1].reshape(m, -1), torch.nn.functional.one_hot(b.actions, k).to(F64).reshape(m, -1)
    target = torch.cat([b.next_obs.reshape(m, -1), b.rewards.reshape(m, -1)], -1)
    w = torch.softmax(mate.mixer.net(obs), -1)  # (M, N)
    expected = torch.zeros((), dtype=F64)
    for comp in range(n):
        pred = mate.decoder.net(torch.cat([z[comp], obs, acts], -1))
        recon = (pred[:, : n * d] - target[:, : n * d]).pow(2).sum(-1) + (pred[:, n * d :] - target[:, n * d :]).pow(2).sum(-1)
        kl = (-0.5 * (1 + logvar[comp] - mu[comp].pow(2) - logvar[comp].exp())).sum(-1)
        expected = expected + (w[:, comp] * (recon + 0.1 * kl)).mean()
    assert got.item() == pytest.approx(expected.item(), rel=1e-12)


def test_mixing_network_shapes():
    single, released = MixingNetwork(6, 3, 0), MixingNetwork(6, 3, 64)
    assert [type(m).__name__ for m in single.net] == ["Linear"]
    assert [type(m).__name__ for m in released.net] == ["Linear", "ReLU", "Linear"]
    w = single(torch.randn(5, 6))
    assert w.shape == (5, 3) and torch.allclose(w.sum(-1), torch.ones(5))


# ---------------------------------------------------------------------------------------------
# networks and small pieces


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
    # time steps folded into the batch give the same layer
    x4 = torch.randn(2, 3, 6, 3)
    assert torch.allclose(lin(x4), torch.stack([lin(x4[:, s]) for s in range(3)], 1), atol=1e-6)
    # orthogonal init with gain sqrt(2), zero bias
    w = lin.weight[0].t()  # (out=5, in=3): columns orthonormal * sqrt(2)
    assert torch.allclose(w.t() @ w, 2.0 * torch.eye(3), atol=1e-5)
    assert torch.all(lin.bias == 0)


def test_unroll_equals_stepwise_forward_with_resets_at_episode_starts():
    torch.manual_seed(0)
    net = RecurrentMlp(2, 3, 8, 4).double()
    x = torch.randn(2, 5, 3, 3, dtype=F64)  # (n, T, batch, in)
    h0 = torch.randn(2, 3, 8, dtype=F64)
    starts = torch.zeros(5, 3, dtype=torch.bool)
    starts[0, 1] = True  # env 1 starts an episode at t = 0
    starts[3, 0] = True  # env 0 starts one at t = 3
    out, h_end = net.unroll(x, h0, starts)
    h, ref = h0, []
    for s in range(5):
        h = h * (~starts[s]).to(F64)[None, :, None]
        y, h = net(x[:, s], h)
        ref.append(y)
    assert torch.allclose(out, torch.stack(ref, 1), atol=1e-12)
    assert torch.allclose(h_end, h, atol=1e-12)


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
    paper = make_profile("paper")
    assert paper.bootstrap_truncation is True
    # the paper's objective and the optimiser constant of the published runs
    assert (paper.recon_reduction, paper.kl_reduction, paper.encoder_bptt, paper.actor_bptt) == ("sum", "mean", True, False)
    assert (paper.mixture_kl, paper.mixer_architecture, paper.adam_eps) == ("weighted", "linear", 1e-8)
    assert (ref.recon_reduction, ref.encoder_bptt, ref.mixture_kl, ref.mixer_architecture) == ("mean", False, "per_agent", "mlp")
    assert make_config("lbf-8x8-2p-2f").mate.kl_coef == 0.1
    with pytest.raises(TrainingError, match="encoder_bptt"):
        make_config("lbf-8x8-2p-2f", "ind-mate", profile="reference", profile_overrides={"encoder_bptt": True}).validate()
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


def test_the_paper_profile_treats_mpe_time_limits_as_terminal_unless_told_otherwise():
    # measured: bootstrapping MPE's step-25 truncations under per-batch reward standardisation
    # learns a policy worse than the no-op (docs/results/mpe-truncation); other families bootstrap
    for task in ("lbf-8x8-2p-2f", "bpush-small-2ag", "rware-tiny-2ag"):
        assert make_config(task).profile_settings.bootstrap_truncation is True
    for algorithm in ALGORITHMS:
        assert make_config("mpe-navigation-pen1", algorithm).profile_settings.bootstrap_truncation is False
    assert make_config("mpe-navigation-pen50", profile="reference").profile_settings.bootstrap_truncation is False
    told = make_config("mpe-navigation-pen5", profile_overrides={"bootstrap_truncation": True, "adam_eps": None})
    assert told.profile_settings.bootstrap_truncation is True and told.profile_settings.adam_eps == 1e-8
    # every other setting of the profile stays as it is on other families
    mpe, lbf = make_config("mpe-navigation-pen1").profile_settings, make_config("lbf-8x8-2p-2f").profile_settings
    assert {**dataclasses.asdict(mpe), "bootstrap_truncation": True} == dataclasses.asdict(lbf)
    with pytest.raises(TrainingError, match="valid profiles"):
        make_config("mpe-navigation-pen1", profile="fancy")


def test_gumbel_max_sampling_frequencies_match_the_policy():
    logits = torch.log(torch.tensor([0.1, 0.6, 0.3])).expand(60_000, 3)
    actions = (logits + gumbel_noise(logits.shape, torch.Generator().manual_seed(2))).argmax(-1)
    freq = torch.bincount(actions, minlength=3).float() / actions.numel()
    assert torch.allclose(freq, torch.tensor([0.1, 0.6, 0.3]), atol=0.01)
    assert torch.isfinite(gumbel_noise((1000,), torch.Generator().manual_seed(3))).all()


def test_variant_probe_finds_variant_information_and_only_that():
    import numpy as np

    from mate.algo.diagnostics import kl_diagnostics, variant_probe

    rng = np.random.default_rng(0)
    episodes = np.repeat(np.arange(40), 25)  # 40 episodes of 25 steps
    variants = np.repeat(np.arange(40) // 2 % 4, 25)  # each variant in both halves
    informative = np.eye(4)[variants] @ rng.normal(size=(4, 6)) + 0.3 * rng.normal(size=(1000, 6))
    res = variant_probe(informative, variants, episodes, 4)
    assert res["accuracy"] > 0.95 and res["chance"] == pytest.approx(0.25)
    noise = rng.normal(size=(1000, 6))
    assert variant_probe(noise, variants, episodes, 4)["accuracy"] < 0.45
    assert variant_probe(noise[:25], variants[:25], episodes[:25], 4) == {}  # one episode: no held-out half
    m = {"mate/kl_per_dim": torch.tensor([0.5, 0.0, 2.0]), "mate/mu_variance": torch.tensor([[0.2, 0.001, 0.05], [0.0, 0.0, 0.5]])}
    assert kl_diagnostics(m) == {"mate/kl_dim_0": 0.5, "mate/kl_dim_1": 0.0, "mate/kl_dim_2": 2.0, "mate/active_units": 1.5}


def test_every_mate_algorithm_has_its_torch_class() -> None:
    from mate.algo.mate import MATE_VARIANTS
    from mate.config.registry import MATE_ALGORITHMS

    assert tuple(MATE_VARIANTS) == MATE_ALGORITHMS
    assert all(cls.variant == name for name, cls in MATE_VARIANTS.items())
