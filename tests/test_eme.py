"""EME's pieces against the paper's definitions (Eq. 9-10, Proposition 3), on real renders where it matters."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from eme_nav.bonus.counts import CountConfig, EpisodicCounter, pose_keys
from eme_nav.bonus.eme import EME, EMEConfig, policy_kl, reward_gap, steps_for, zeta_scale
from eme_nav.bonus.replay import RolloutReplay
from eme_nav.errors import ConfigError
from eme_nav.render.camera import CameraConfig
from eme_nav.rl.encoder import EncoderConfig, obs_to_tensor
from eme_nav.rl.policy import ActorCritic
from eme_nav.rl.storage import RolloutStorage
from eme_nav.sim.simulator import SimConfig, World

RES = 64


def views(scene: str, n: int, seed: int) -> torch.Tensor:
    world = World.load(scene, SimConfig(camera=CameraConfig(RES, RES)))
    rng = np.random.default_rng(seed)
    pos = np.stack([world.navmap.sample_navigable_point(rng) for _ in range(n)])
    v = world.renderer.render(pos, rng.uniform(0, 360, n), semantic=False)
    return obs_to_tensor({"rgb": v.rgb, "depth": v.depth[..., None]}, EncoderConfig())


@pytest.fixture(scope="module")
def seen() -> torch.Tensor:
    return views("scenes/train/train_000", 192, 0)


@pytest.fixture(scope="module")
def unseen() -> torch.Tensor:
    return views("scenes/test/test_003", 192, 1)


def eme(**kw) -> EME:
    return EME(4, RES, RES, 3, 2, EMEConfig(**kw), seed=0)


def test_distance_is_zero_on_identical_states_and_symmetric_after_training(seen):
    bonus = eme()
    policy = ActorCritic(EncoderConfig(hidden=32), RES, RES, 3)
    x, nx = seen[:96], seen[96:]
    r = torch.zeros(96)
    logits = policy(x, policy.initial_hidden(96), torch.ones(96))[0].detach()
    for _ in range(5):
        perm = torch.randperm(96)
        target = bonus.metric_target(x, nx, r, logits, torch.zeros(96, dtype=torch.bool), perm)["target"]
        loss = bonus.metric_loss(x, target, perm)
        bonus.optimizer.zero_grad()
        loss.backward()
        bonus.optimizer.step()
    with torch.no_grad():
        assert bonus.distance(x, x).abs().max() < 1e-5
        assert torch.allclose(bonus.distance(x, nx), bonus.distance(nx, x))
        assert (bonus.distance(x, nx) > 0).all()


def test_kl_term_is_zero_for_identical_policies_and_positive_otherwise():
    logits = torch.randn(10, 3)
    assert policy_kl(logits, logits).abs().max() < 1e-6
    assert policy_kl(logits, logits + torch.tensor([2.0, 0.0, -1.0])).min() > 0


def test_variance_correction_recovers_the_gap_of_expected_rewards():
    """Proposition 3: E[(r_i - r_j)^2] - var(r_i) - var(r_j) = (E r_i - E r_j)^2 for independent r_i, r_j."""
    rng = np.random.default_rng(0)
    for mu_i, sd_i, mu_j, sd_j in [(1.0, 0.5, 0.2, 0.3), (0.0, 1.0, 0.0, 2.0), (3.0, 0.1, -1.0, 1.5)]:
        ri, rj = rng.normal(mu_i, sd_i, 200_000), rng.normal(mu_j, sd_j, 200_000)
        sq = torch.tensor(np.mean((ri - rj) ** 2))
        gap = reward_gap(sq.sqrt(), torch.tensor(0.0), torch.tensor(sd_i**2), torch.tensor(sd_j**2))
        assert gap.item() == pytest.approx(abs(mu_i - mu_j), abs=0.03)
        naive = np.sqrt(sq.item())  # without the correction the gap is overestimated
        assert naive > abs(mu_i - mu_j) + 0.1


def test_the_reward_gap_skips_the_ensemble_only_where_the_rewards_of_a_pair_are_equal(seen):
    bonus = eme()
    x = seen[:32]
    logits = torch.randn(32, 3, generator=torch.Generator().manual_seed(0))
    perm = torch.randperm(32, generator=torch.Generator().manual_seed(1))
    r = torch.zeros(32)
    r[[3, 9, 20]] = torch.tensor([1.0, 0.5, 1.0])  # a sparse reward: most pairs have equal rewards
    zeta = bonus.rewards.zeta(x, logits)
    full = reward_gap(r, r[perm], zeta, zeta[perm])  # the ensemble on every state
    with torch.no_grad():
        assert torch.allclose(bonus.pair_reward_gap(x, r, logits, perm), full, atol=1e-6)
        assert (full[r == r[perm]] == 0).all() and (full[r != r[perm]] > 0).all()
        assert (bonus.pair_reward_gap(x, torch.zeros(32), logits, perm) == 0).all()  # reward-free: no pass at all


def test_eq9_loss_decreases_on_a_fixed_batch(seen):
    bonus = eme(lr=3e-4)
    x, nx, r = seen[:64], seen[64:128], torch.zeros(64)
    logits = torch.randn(64, 3, generator=torch.Generator().manual_seed(1))
    perm = torch.randperm(64, generator=torch.Generator().manual_seed(2))
    target = bonus.metric_target(x, nx, r, logits, torch.zeros(64, dtype=torch.bool), perm)["target"]
    losses = []
    for _ in range(40):
        loss = bonus.metric_loss(x, target, perm)
        bonus.optimizer.zero_grad()
        loss.backward()
        bonus.optimizer.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])


def test_scale_factor_is_above_one_on_unseen_states_and_near_one_on_well_visited(seen, unseen):
    bonus = eme()
    a, r = torch.zeros(len(seen), dtype=torch.long), torch.zeros(len(seen))
    g = torch.Generator().manual_seed(0)
    for _ in range(150):  # the reward models regress the (reward-free) 0 on the visited states
        idx = torch.randint(0, len(seen), (64,), generator=g)
        loss = bonus.reward_loss(seen[idx], a[idx], r[idx], torch.ones(64, bonus.config.ensemble))
        bonus.optimizer.zero_grad()
        loss.backward()
        bonus.optimizer.step()
    forward = torch.tensor([0.0, -1e9, -1e9]).expand(len(seen), 3)  # a policy that takes the trained action
    with torch.no_grad():
        reference = bonus.zeta(seen, forward).mean()  # the rollout's own mean: the ensemble trained on these states
        f_seen = zeta_scale(bonus.zeta(seen, forward), reference, bonus.config.max_scale)
        f_unseen = zeta_scale(bonus.zeta(unseen, forward), reference, bonus.config.max_scale)
    assert f_seen.median() == pytest.approx(1.0) and f_seen.mean() < 1.6
    assert f_unseen.mean() > 1.5 * f_seen.mean() and f_unseen.median() > 1.3
    assert f_unseen.max() > 5.0 and f_unseen.max() <= bonus.config.max_scale  # spans (1, M]


def test_raw_variance_alone_would_pin_the_factor_at_one(seen):
    """The public release's defect: clamp(zeta, 1, M) with raw zeta < 1 is always 1."""
    bonus = eme()
    with torch.no_grad():
        zeta = bonus.rewards.zeta(seen, torch.zeros(len(seen), 3))
    assert zeta.max() < 1.0
    assert torch.all(torch.clamp(zeta, 1.0, 30.0) == 1.0)


def test_zeta_scale_puts_the_reference_at_one_and_k_times_it_at_min_k_m():
    zeta = torch.tensor([0.5, 1.0, 2.0, 7.0, 100.0]) * 1e-5
    assert zeta_scale(zeta, 1e-5, 30.0).tolist() == pytest.approx([1.0, 1.0, 2.0, 7.0, 30.0])


def test_the_zeta_reference_is_the_scored_rollout_under_the_current_ensemble(seen):
    """No lag: the factor's reference is this rollout's mean zeta, so about a third of the
    transitions of a real rollout get a factor above 1 (a lagged, larger reference pins it at 1)."""
    bonus = eme()
    batch = _rollout(seen).transitions()
    terms = bonus.terms(batch)
    with torch.no_grad():
        zeta = bonus.zeta(batch.flat("x"), batch.flat("logits"))
    assert torch.allclose(terms["scale"].reshape(-1), zeta_scale(zeta, zeta.mean(), 30.0))
    assert bonus.stats()["scale_mean"] == pytest.approx(terms["scale"].mean().item(), rel=1e-5)
    above = bonus.stats()["scale_above_one"]
    assert 0.1 < above < 0.9 and above == pytest.approx((terms["scale"] > 1).float().mean().item())
    assert bonus.stats()["zeta_raw"] == pytest.approx(zeta.mean().item(), rel=1e-5)


def _rollout(x: torch.Tensor, t: int = 16, n: int = 2) -> RolloutStorage:
    s = RolloutStorage(t, n, tuple(x.shape[1:]), 3)
    s.x[:] = x[: t * n].view(t, n, *x.shape[1:])
    s.next_x[:-1] = s.x[1:]
    s.next_x[-1] = x[t * n : t * n + n]
    s.logits[:] = torch.randn(t, n, 3, generator=torch.Generator().manual_seed(3))
    s.episode_start[0] = True
    s.poses[:, :, 0] = torch.arange(t).float()[:, None] * 0.25
    s.next_poses[:, :, 0] = s.poses[:, :, 0] + 0.25
    return s


def test_compute_equals_distance_times_factor_and_update_trains(seen):
    bonus = eme()
    storage = _rollout(seen)
    b = bonus.compute(storage.transitions())
    x, nx = storage.transitions().flat("x"), storage.transitions().flat("next_x")
    with torch.no_grad():
        zeta = bonus.zeta(x, storage.transitions().flat("logits"))
        expected = bonus.distance(x, nx) * zeta_scale(zeta, zeta.mean(), bonus.config.max_scale)
    assert torch.allclose(b.reshape(-1), expected, rtol=1e-4)
    assert (b >= 0).all() and torch.isfinite(b).all()
    before = [p.clone() for p in bonus.metric.parameters()]
    metrics = bonus.update(storage.transitions())
    assert set(metrics) == {
        "metric_loss",
        "target",
        "reward_gap",
        "bootstrap",
        "kl",
        "reward_loss",
        "d_E_now",
        "d_E_initial",
        "d_E_drift",
        "replay",
    }
    assert metrics["reward_gap"] == 0.0  # reward-free: |r_i - r_j| = 0, so Proposition 3's gap is 0
    assert any(not torch.equal(p0, p1) for p0, p1 in zip(before, bonus.metric.parameters()))


def test_zeta_is_the_expectation_over_the_policy_not_the_action_taken(seen):
    """Eq. 8: zeta(s) = sum_a pi(a|s) Var_k g_k(s, a); the action taken does not enter."""
    bonus = eme()
    x = seen[:32]
    logits = torch.randn(32, 3, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        per_action = bonus.rewards(x).var(dim=1, unbiased=False)  # (B, A)
        zeta = bonus.zeta(x, logits)
        one_hot = bonus.zeta(x, torch.tensor([0.0, -1e9, -1e9]).expand(32, 3))  # pi = always action 0
    assert torch.allclose(zeta, (torch.softmax(logits, -1) * per_action).sum(-1), rtol=1e-5)
    assert torch.allclose(one_hot, per_action[:, 0], rtol=1e-5)


def test_the_update_draws_from_a_replay_of_past_rollouts_and_trains_the_metric(seen):
    """Algorithm 1: D_tau keeps past rollouts (up to its capacity); the metric moves away from
    its initialisation under training, and the drift is what the update reports."""
    bonus = eme(replay=64, updates=640, lr=1e-3)  # 64 transitions: two rollouts of 16 x 2; 20 steps for 32 new ones
    first, second, third = (_rollout(seen[k:]).transitions() for k in (0, 40, 80))
    m1 = bonus.update(first)
    assert len(bonus.replay) == 32 and m1["d_E_drift"] > 0
    bonus.update(second)
    assert len(bonus.replay) == 64
    m3 = bonus.update(third)
    assert len(bonus.replay) == 64  # the oldest rollout made room
    kept = [c["frames"][:32].float() for c in bonus.replay.chunks]
    assert not any(torch.allclose(k, first.flat("x"), atol=2e-3) for k in kept)
    assert any(torch.allclose(k, third.flat("x"), atol=2e-3) for k in kept)
    assert m3["d_E_drift"] > m1["d_E_drift"] and m3["d_E_initial"] > 0


def test_replay_returns_each_transition_with_its_true_successor(seen):
    """The successor of a stored transition is the next row, or next_x at episode ends and the last step."""
    storage = _rollout(seen)
    storage.terminated[5, 1] = True
    storage.next_x[5, 1] = seen[-1]
    batch = storage.transitions()
    replay = RolloutReplay(1000)
    replay.add(batch, tag=torch.arange(32))
    mb = replay.sample(400, torch.Generator().manual_seed(0))
    x, nx = batch.flat("x"), batch.flat("next_x")
    for i, tag in enumerate(mb["tag"].tolist()):
        assert torch.allclose(mb["x"][i], x[tag], atol=2e-3) and torch.allclose(mb["next_x"][i], nx[tag], atol=2e-3)
        assert mb["terminated"][i] == batch.flat("terminated")[tag]
    assert mb["x"].is_contiguous(memory_format=torch.channels_last)


def test_gradient_steps_scale_with_the_rollout_size():
    assert steps_for(32, 1024) == 32 and steps_for(32, 2048) == 64 and steps_for(32, 32) == 1 and steps_for(8, 16) == 1


def test_the_bootstrapped_term_stops_at_termination(seen):
    bonus = eme()
    x, nx, r, logits = seen[:8], seen[8:16], torch.zeros(8), torch.zeros(8, 3)
    perm = torch.roll(torch.arange(8), 1)
    live = bonus.metric_target(x, nx, r, logits, torch.zeros(8, dtype=torch.bool), perm)
    ended = torch.zeros(8, dtype=torch.bool)
    ended[3] = True  # pairs (3, perm[3]) and (i, 3) with perm[i] == 3 lose the bootstrap
    cut = bonus.metric_target(x, nx, r, logits, ended, perm)
    dead = ended | ended[perm]
    assert (cut["bootstrap"][dead] == 0).all() and torch.equal(cut["bootstrap"][~dead], live["bootstrap"][~dead])
    assert (live["bootstrap"] > 0).all() and (cut["kl"] == 0).all()


def test_ablations_static_and_episodic(seen):
    storage = _rollout(seen)
    static = eme(scale="static")
    with torch.no_grad():
        d = static.distance(storage.transitions().flat("x"), storage.transitions().flat("next_x"))
    assert torch.allclose(static.compute(storage.transitions()).reshape(-1), d, rtol=1e-4)
    ep = eme(scale="episodic")
    storage.poses[:] = 0.0
    storage.next_poses[:] = 0.0  # the agent never moves: with its start counted, the count grows 2, 3, 4, ...
    b = ep.compute(storage.transitions())
    with torch.no_grad():
        d = ep.distance(storage.transitions().flat("x"), storage.transitions().flat("next_x")).view(16, 2)
    counts = torch.arange(2, 18).float()[:, None]
    assert torch.allclose(b, d / counts.sqrt(), rtol=1e-4)
    with pytest.raises(ConfigError):
        EMEConfig(scale="count")


def test_episodic_counter_keys_and_resets():
    cfg = CountConfig(cell=0.5, heading_bins=12)
    poses = torch.tensor(
        [[[0.1, 0.1, 0.0, 5.0]], [[0.2, 0.3, 0.0, 20.0]], [[0.2, 0.3, 0.0, 40.0]], [[0.9, 0.3, 0.0, 40.0]]]
    )
    keys = pose_keys(poses, cfg)
    assert keys[0, 0] == keys[1, 0] and keys[1, 0] != keys[2, 0] and keys[2, 0] != keys[3, 0]
    counter = EpisodicCounter(1, cfg)
    starts = torch.tensor([[True], [False], [False], [False]])
    nxt = poses.roll(-1, 0)  # s_{t+1} = the next row's pose: 1, 2, 3, 0
    # the episode's first state (pose 0) is counted at its start, so s_4 = pose 0's key is a revisit
    assert counter.visit(poses, nxt, starts)[:, 0].tolist() == [2, 1, 1, 3]
    assert counter.visit(poses[:2], nxt[:2], torch.tensor([[False], [False]]))[:, 0].tolist() == [4, 2]  # same episode
    assert counter.visit(poses[:2], nxt[:2], torch.tensor([[True], [False]]))[:, 0].tolist() == [2, 1]  # a new one


def test_m_is_emes_own_setting_30_by_default_and_an_option():
    """M is declared once, as EMEConfig.max_scale (the paper's 30); runs set it as --bonus-option max_scale=M."""
    from eme_nav.bonus.registry import BonusSpec, make_bonus

    assert EMEConfig().max_scale == 30.0 and "max_scale" not in BonusSpec.__dataclass_fields__
    spec = BonusSpec(4, 36, 36, 3, 2, options=(("max_scale", 12),))
    for name, scale in (("eme", "zeta"), ("eme-static", "static"), ("eme-ep", "episodic")):
        config = make_bonus(name, spec).config
        assert (config.max_scale, config.scale) == (12.0, scale)
    with pytest.raises(ConfigError, match="M must be >= 1"):
        EMEConfig(max_scale=0.5)
