"""Task embeddings: where gradients flow (and where they must not), how the encoder state is
carried while acting, and that the update's unroll reproduces the acting-time embeddings."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402
import torch  # noqa: E402

from mate.algo.buffer import Rollout  # noqa: E402
from mate.algo.maa2c import Maa2c  # noqa: E402
from mate.algo.mate import CenMate, make_mate  # noqa: E402
from mate.algo.rollout import EmbeddingRollout, RolloutCollector  # noqa: E402
from mate.config.profile import make_profile  # noqa: E402
from mate.config.train import Maa2cConfig, MateConfig  # noqa: E402

torch.set_num_threads(1)
N, D, K, E, T = 2, 6, 5, 4, 5
VARIANTS = ["ind-mate", "cen-mate", "mix-mate"]


def _models(variant, profile="paper", **overrides):
    p = make_profile(profile, **overrides)
    mate = make_mate(variant, N, D, K, MateConfig(), p)
    agent = Maa2c(N, D, K, mate.emb_dim, Maa2cConfig(num_envs=E, actor_hidden=16, critic_hidden=16), p)
    return mate, agent


def _batch(mate, agent, seed=0, done_at=None):
    g = torch.Generator().manual_seed(seed)
    b = Rollout.allocate(T, E, N, D, agent.emb_dim, agent.cfg.actor_hidden, mate.n_encoders, mate.cfg.encoder_hidden)
    b.obs.copy_(torch.rand(T + 1, E, N, D, generator=g))
    b.next_obs.copy_(b.obs[1:])
    b.actions.copy_(torch.randint(0, K, (T, E, N), generator=g))
    b.rewards.copy_(torch.rand(T, E, N, generator=g))
    b.encoder_hidden.copy_(torch.rand(b.encoder_hidden.shape, generator=g))
    b.prev_done.fill_(False)
    if done_at is not None:
        b.terminated[done_at] = True
    return b


def _snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def _changed(before, module):
    return any(not torch.equal(a, b) for a, b in zip(before, module.parameters(), strict=True))


@pytest.mark.parametrize("variant", VARIANTS)
def test_no_rl_gradient_reaches_encoders(variant):
    torch.manual_seed(0)
    mate, agent = _models(variant)
    batch = _batch(mate, agent)
    # embeddings computed WITH autograd: only the update's stop-gradient protects the encoders
    packed = mate.encode_segment(batch)  # (encoders, T, E, 2d)
    assert packed.requires_grad
    batch.emb = torch.stack([mate.packed_embedding(packed[:, s]) for s in range(T)])
    mate.zero_grad(set_to_none=True)
    agent.update(batch, agent.returns(batch, batch.emb[-1].detach()))
    assert all(p.grad is None for p in mate.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.actors.parameters())


def _last_step_grads(mate, batch):
    """Gradient of the MATE loss of the segment's last transitions w.r.t. every observation and
    the stored encoder state at the segment's start."""
    batch.obs.requires_grad_(True)
    batch.encoder_hidden.requires_grad_(True)
    valid = torch.zeros(T, E, dtype=torch.bool)
    valid[-1] = True
    loss, _ = mate.loss(batch, valid)
    loss.backward()
    return batch.obs.grad.abs().sum((1, 2, 3)), batch.encoder_hidden.grad[:, 0].abs().sum()


@pytest.mark.parametrize("variant", VARIANTS)
def test_bptt_reaches_earlier_steps_and_stops_at_episode_starts(variant):
    torch.manual_seed(0)
    mate, agent = _models(variant)
    obs_grad, h0_grad = _last_step_grads(mate, _batch(mate, agent))
    assert torch.all(obs_grad[:T] > 0), obs_grad  # every earlier transition of the segment
    assert h0_grad > 0  # and the state the segment started from
    # an episode ends at t = 1: the loss at t = T−1 no longer reaches transitions 0 and 1
    obs_grad, h0_grad = _last_step_grads(mate, _batch(mate, agent, done_at=1))
    assert torch.all(obs_grad[:2] == 0) and torch.all(obs_grad[2:T] > 0), obs_grad
    assert h0_grad == 0
    # an episode starting at the segment's first step: no gradient into the stored state
    b = _batch(mate, agent)
    b.prev_done.fill_(True)
    assert _last_step_grads(mate, b)[1] == 0


@pytest.mark.parametrize("variant", VARIANTS)
def test_without_bptt_the_stored_states_are_constants(variant):
    torch.manual_seed(0)
    mate, agent = _models(variant, encoder_bptt=False)
    obs_grad, h0_grad = _last_step_grads(mate, _batch(mate, agent))
    assert torch.all(obs_grad[: T - 1] == 0) and obs_grad[T - 1] > 0
    assert h0_grad == 0


def test_actor_bptt_setting():
    """Without BPTT the actors restart every step from the state stored while acting; with it they
    unroll from the segment's first stored state, so the later stored states are unused."""
    for bptt in (False, True):
        torch.manual_seed(0)
        mate, agent = _models("ind-mate", actor_bptt=bptt)
        b = _batch(mate, agent)
        b.actor_hidden.copy_(torch.rand(b.actor_hidden.shape))
        b.actor_hidden.requires_grad_(True)
        loss, _ = agent.loss(b, torch.rand(T, E, N))
        loss.backward()
        g = b.actor_hidden.grad.abs().sum((0, 2, 3))  # per step
        assert g[0] > 0
        if bptt:
            assert torch.all(g[1:] == 0), g
        else:
            assert torch.all(g[1:] > 0), g


@pytest.mark.parametrize("profile,learns", [("paper", True), ("reference", False)])
def test_mixer_learns_under_paper_fixed_under_reference(profile, learns):
    torch.manual_seed(0)
    mate, agent = _models("mix-mate", profile)
    mixer0, enc0, dec0 = _snapshot(mate.mixer), _snapshot(mate.encoders), _snapshot(mate.decoder)
    for s in range(3):
        m = mate.update(_batch(mate, agent, seed=s), torch.ones(T, E, dtype=torch.bool))
        assert m and all(bool(torch.isfinite(v).all()) for v in m.values())
    assert _changed(mixer0, mate.mixer) is learns
    if not learns:
        assert all(p.grad is None or p.grad.abs().sum() == 0 for p in mate.mixer.parameters())
    assert _changed(enc0, mate.encoders) and _changed(dec0, mate.decoder)


def test_frozen_mate_does_not_update():
    mate, agent = _models("mix-mate")
    mate.freeze()
    before = _snapshot(mate)
    assert mate.update(_batch(mate, agent), torch.ones(T, E, dtype=torch.bool)) == {}
    assert not _changed(before, mate)


def test_kl_reduction_sum_vs_mean():
    losses = {}
    for red in ("mean", "sum"):
        torch.manual_seed(1)
        mate, agent = _models("ind-mate", kl_reduction=red)
        b = _batch(mate, agent)
        torch.manual_seed(2)
        _, m = mate.loss(b, torch.ones(T, E, dtype=torch.bool))
        losses[red] = m["mate/kl_loss"].item()
    # summed over T·E transitions and 2 encoders vs averaged
    assert losses["sum"] == pytest.approx(T * E * N * losses["mean"], rel=1e-5)


@pytest.mark.parametrize("variant", VARIANTS)
def test_update_unroll_reproduces_the_acting_embeddings(variant):
    """The encoders' unroll in the update, from the stored state at the segment's start, gives
    exactly the embeddings the agents acted on (paper profile), across episode ends."""
    torch.manual_seed(0)
    p = make_profile("paper")
    mate = make_mate(variant, 2, 6, 5, MateConfig(), p)
    agent = Maa2c(2, 6, 5, mate.emb_dim, Maa2cConfig(num_envs=3, actor_hidden=16, critic_hidden=16), p)
    env = fake_env.VecEnv("fake-grid-2ag", 3, seed=0)
    collector = RolloutCollector(env, agent, mate, p, 8, seed=0)
    ends = 0
    for _ in range(4):  # several rollouts, so segments start mid-episode and episodes end inside
        b = collector.collect(on_episode=lambda ep, steps: None)
        ends += int(b.done.sum())
        with torch.no_grad():
            packed = mate.encode_segment(b)  # (encoders, T, E, 2d): after consuming transition t
        emb_after = torch.stack([mate.packed_embedding(packed[:, s]) for s in range(8)])  # (T, E, N, 2d)
        keep = ~b.done[:-1]
        assert torch.allclose(emb_after[:-1][keep], b.emb[1:][keep], atol=1e-6)
        assert torch.allclose(emb_after[b.done], b.final_emb[b.done], atol=1e-6)
    assert ends > 0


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
