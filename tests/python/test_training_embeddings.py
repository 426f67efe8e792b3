"""Gradient flow and encoder-state handling of the MATE variants."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402
import torch  # noqa: E402

from mate.config import Maa2cConfig, MateConfig, make_profile  # noqa: E402
from mate.embeddings import CenMate, EmbeddingRollout, make_mate  # noqa: E402
from mate.maa2c import Maa2c, Rollout, maa2c_update  # noqa: E402

torch.set_num_threads(1)
N, D, K, E, T = 2, 6, 5, 4, 5


def _batch(mate, agent, seed=0, done_at=None):
    g = torch.Generator().manual_seed(seed)
    b = Rollout.allocate(T, E, N, D, agent.emb_dim, agent.cfg.actor_hidden, mate.n_encoders, mate.cfg.encoder_hidden)
    b.obs.copy_(torch.rand(T + 1, E, N, D, generator=g))
    b.next_obs.copy_(b.obs[1:])
    b.actions.copy_(torch.randint(0, K, (T, E, N), generator=g))
    b.rewards.copy_(torch.rand(T, E, N, generator=g))
    if done_at is not None:
        b.terminated[done_at] = True
    return b


@pytest.mark.parametrize("variant", ["ind-mate", "cen-mate", "mix-mate"])
def test_no_rl_gradient_reaches_encoders(variant):
    torch.manual_seed(0)
    mate = make_mate(variant, N, D, K, MateConfig(), make_profile("paper"))
    agent = Maa2c(N, D, K, mate.emb_dim, Maa2cConfig(num_envs=E), make_profile("paper"))
    batch = _batch(mate, agent)
    # embeddings computed WITH autograd enabled: only the stop-gradient protects the encoder
    flat = batch.obs[:T].reshape(T * E, N, D)
    mu, logvar, _ = mate.encode(flat, batch.actions.reshape(T * E, N), batch.rewards.reshape(T * E, N), mate.initial_hidden(T * E))
    assert mu.requires_grad
    batch.emb = mate.agent_embedding(mu, logvar).reshape(T, E, N, -1)
    mate.zero_grad(set_to_none=True)
    maa2c_update(agent, batch, batch.emb[-1], torch.zeros(E, dtype=torch.bool))
    assert all(p.grad is None for p in mate.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.actors.parameters())


def _snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def _changed(before, module):
    return any(not torch.equal(a, b) for a, b in zip(before, module.parameters(), strict=False))


@pytest.mark.parametrize("profile,learns", [("paper", True), ("reference", False)])
def test_mixer_learns_under_paper_fixed_under_reference(profile, learns):
    torch.manual_seed(0)
    mate = make_mate("mix-mate", N, D, K, MateConfig(), make_profile(profile))
    agent = Maa2c(N, D, K, mate.emb_dim, Maa2cConfig(num_envs=E), make_profile(profile))
    mixer0, enc0, dec0 = _snapshot(mate.mixer), _snapshot(mate.encoders), _snapshot(mate.decoder)
    for s in range(3):
        b = _batch(mate, agent, seed=s)
        m = mate.update(b.obs[:T], b.actions, b.rewards, b.next_obs, b.encoder_hidden, torch.ones(T, E, dtype=torch.bool))
        assert m and all(torch.isfinite(torch.tensor(v)) for v in m.values())
    assert _changed(mixer0, mate.mixer) is learns
    if not learns:
        assert all(p.grad is None for p in mate.mixer.parameters())
    assert _changed(enc0, mate.encoders) and _changed(dec0, mate.decoder)


def test_frozen_mate_does_not_update():
    mate = make_mate("mix-mate", N, D, K, MateConfig(), make_profile("paper"))
    agent = Maa2c(N, D, K, mate.emb_dim, Maa2cConfig(num_envs=E), make_profile("paper"))
    mate.freeze()
    before = _snapshot(mate)
    b = _batch(mate, agent)
    assert mate.update(b.obs[:T], b.actions, b.rewards, b.next_obs, b.encoder_hidden, torch.ones(T, E, dtype=torch.bool)) == {}
    assert not _changed(before, mate)


def test_kl_reduction_sum_vs_mean():
    torch.manual_seed(0)
    obs, act, rew = torch.rand(10, N, D), torch.randint(0, K, (10, N)), torch.rand(10, N)
    losses = {}
    for red in ("mean", "sum"):
        torch.manual_seed(1)
        mate = make_mate("ind-mate", N, D, K, MateConfig(), make_profile("paper", kl_reduction=red))
        torch.manual_seed(2)
        _, m = mate.loss(obs, act, rew, obs, mate.initial_hidden(10))
        losses[red] = m["mate/kl_loss"].item()
    # sum over 10 samples and 2 encoders vs mean over them
    assert losses["sum"] == pytest.approx(20 * losses["mean"], rel=1e-5)


def _run_rollout(mate, profile, transitions, dones, evaluation=False):
    """Feed `transitions` (list of (obs, act, rew)) and return embeddings used and hiddens."""
    roll = EmbeddingRollout(mate, 1, N, D, make_profile(profile), evaluation=evaluation)
    embs, hiddens = [], []
    for t, ((o, a, r), d) in enumerate(zip(transitions, dones, strict=False)):
        emb, h = roll.before_act(o, t % T)
        embs.append(emb.clone())
        hiddens.append(h.clone())
        roll.after_step(o, a, r, torch.tensor([d]))
    return embs, hiddens


def _transitions(seed, n=4):
    g = torch.Generator().manual_seed(seed)
    return [(torch.rand(1, N, D, generator=g), torch.randint(0, K, (1, N), generator=g), torch.rand(1, N, generator=g)) for _ in range(n)]


@pytest.mark.parametrize("variant", ["ind-mate", "cen-mate", "mix-mate"])
def test_encoder_state_carried_and_reset_under_paper(variant):
    torch.manual_seed(0)
    mate = make_mate(variant, N, D, K, MateConfig(), make_profile("paper"))
    a, b = _transitions(1), _transitions(2)
    mixed = [b[0]] + a[1:]  # only transition 0 differs
    ea, ha = _run_rollout(mate, "paper", a, [False] * 4)
    eb, _ = _run_rollout(mate, "paper", mixed, [False] * 4)
    assert torch.all(ea[0] == 0)  # first step of an episode: the prior [0, 0]
    assert ha[1].abs().sum() > 0  # hidden state carried
    assert not torch.allclose(ea[2], eb[2])  # the embedding at t=2 still depends on transition 0
    # an episode end after step 1 resets: embeddings from t=3 on no longer depend on transition 0
    ea, ha = _run_rollout(mate, "paper", a, [False, True, False, False])
    eb, _ = _run_rollout(mate, "paper", mixed, [False, True, False, False])
    assert torch.all(ea[2] == 0) and torch.all(ha[2] == 0)
    assert torch.allclose(ea[3], eb[3])


@pytest.mark.parametrize("variant", ["ind-mate", "mix-mate", "cen-mate"])
def test_encoder_state_not_carried_under_reference(variant):
    torch.manual_seed(0)
    mate = make_mate(variant, N, D, K, MateConfig(), make_profile("reference"))
    a, b = _transitions(1), _transitions(2)
    mixed = [b[0]] + a[1:]
    ea, ha = _run_rollout(mate, "reference", a, [False] * 4)
    eb, _ = _run_rollout(mate, "reference", mixed, [False] * 4)
    # embedding at t is a function of transition t-1 only
    assert torch.allclose(ea[2], eb[2]) and torch.allclose(ea[3], eb[3])
    assert not torch.allclose(ea[1], eb[1])
    assert all(torch.all(h == 0) for h in ha[1:])
    # the first step of a new episode encodes the previous episode's last transition
    ec, _ = _run_rollout(mate, "reference", a, [False, True, False, False])
    assert torch.allclose(ec[2], ea[2])


def test_reference_cen_carries_state_only_into_batch_first_step():
    torch.manual_seed(0)
    mate = make_mate("cen-mate", N, D, K, MateConfig(), make_profile("reference"))
    assert isinstance(mate, CenMate)
    trans = _transitions(3, n=T + 1)
    _, hs = _run_rollout(mate, "reference", trans, [False] * (T + 1))
    assert all(torch.all(h == 0) for h in hs[1:T])
    assert hs[T].abs().sum() > 0  # step 0 of the next batch starts from the previous state


@pytest.mark.parametrize("variant", ["ind-mate", "cen-mate", "mix-mate"])
def test_update_from_the_encoder_cache_equals_re_encoding(variant):
    """Under the paper alignment the update takes the encoders' forward from the acting-time
    cache (`EmbeddingRollout.attach_cache`) and backpropagates by hand: the same loss and the
    same parameters after the step as re-encoding the transitions with autograd."""
    torch.manual_seed(0)
    mates = [make_mate(variant, N, D, K, MateConfig(), make_profile("paper")) for _ in range(2)]
    mates[1].load_state_dict(mates[0].state_dict())
    agent = Maa2c(N, D, K, mates[0].emb_dim, Maa2cConfig(num_envs=E), make_profile("paper"))
    b = _batch(mates[0], agent)
    roll = EmbeddingRollout(mates[0], E, N, D, make_profile("paper"))
    cache = roll.attach_cache(T)
    assert cache is not None
    with torch.inference_mode():
        for t in range(T):
            _, h_in = roll.before_act(b.obs[t], t)
            b.encoder_hidden[t].copy_(h_in)
            done = b.terminated[t]
            roll.after_step(b.obs[t], b.actions[t], b.rewards[t], done, step=t)
    roll.release_cache()
    assert cache.valid
    args = (b.obs[:T], b.actions, b.rewards, b.next_obs, b.encoder_hidden, torch.ones(T, E, dtype=torch.bool))
    torch.manual_seed(1)
    got = mates[0].update_lazy(*args, cache=cache)
    assert not cache.valid
    torch.manual_seed(1)
    ref = mates[1].update_lazy(*args)
    for key, value in ref.items():
        assert torch.allclose(got[key], value, rtol=1e-5, atol=1e-6), key
    for p, q in zip(mates[0].parameters(), mates[1].parameters(), strict=True):
        assert torch.allclose(p, q, rtol=1e-5, atol=1e-6)
    # no cache where acting does not encode as the update does (released alignment), or frozen
    assert EmbeddingRollout(mates[0], E, N, D, make_profile("reference")).attach_cache(T) is None
    mates[1].freeze()
    assert EmbeddingRollout(mates[1], E, N, D, make_profile("paper")).attach_cache(T) is None
