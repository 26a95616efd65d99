"""PPO's pieces: GAE, the bonus reaching the advantages, truncation bootstrap, terminal observations, the update."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError
from eme_nav.rl.encoder import EncoderConfig, obs_to_tensor
from eme_nav.rl.hardware import torch_threads
from eme_nav.rl.normalize import RewardNormalizer, RunningMeanStd
from eme_nav.rl.policy import ActorCritic
from eme_nav.rl.ppo import PPOBatch, PPOConfig, compute_gae, ppo_update
from eme_nav.rl.storage import RolloutStorage
from eme_nav.training.config import BonusSettings, EnvSettings, PolicySettings, RunSettings, TrainConfig
from eme_nav.training.rollout import Rollout
from eme_nav.training.train import advantages_and_returns


@pytest.fixture(autouse=True)
def one_thread():
    """These networks are too small to gain from a second thread, and on cores other processes share an
    OpenMP team waits at every barrier for its busy thread (eme_nav.rl.hardware)."""
    with torch_threads(1):
        yield


def test_gae_matches_a_hand_computation():
    gamma, lam = 0.9, 0.8
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [0.4], [0.3]])
    done = torch.tensor([[False], [True], [False]])
    last = torch.tensor([0.7])
    adv, ret = compute_gae(r, v, done, last, gamma, lam)
    d2 = 2.0 + gamma * 0.7 - 0.3
    d1 = 0.0 - 0.4  # episode ended after step 1: no bootstrap
    d0 = 1.0 + gamma * 0.4 - 0.5
    expected = torch.tensor([[d0 + gamma * lam * d1], [d1], [d2]])
    assert torch.allclose(adv, expected)
    assert torch.allclose(ret, adv + v)


def _storage(t=6, n=2):
    s = RolloutStorage(t, n, (1, 2, 2), 3)
    s.values.uniform_(-1, 1, generator=torch.Generator().manual_seed(0))
    return s


def test_a_bonus_changes_the_advantages():
    s, ppo = _storage(), PPOConfig()
    last = torch.zeros(2)
    base, _ = advantages_and_returns(s, torch.zeros(6, 2), last, ppo)
    bonus = torch.zeros(6, 2)
    bonus[3, 1] = 1.0
    shaped, _ = advantages_and_returns(s, bonus, last, ppo)
    changed = (shaped - base).abs() > 1e-6
    assert changed[:4, 1].all() and not changed[4:, 1].any() and not changed[:, 0].any()


def test_truncation_bootstraps_the_terminal_value_and_termination_does_not():
    ppo = PPOConfig(gamma=0.5, gae_lambda=1.0)
    s = _storage(t=1, n=2)
    s.values.zero_()
    s.truncated[0, 0] = True
    s.terminated[0, 1] = True
    s.bootstrap[0] = torch.tensor([4.0, 4.0])  # only the truncated episode may use it
    adv, _ = advantages_and_returns(s, torch.zeros(1, 2), torch.tensor([100.0, 100.0]), ppo)
    assert adv.tolist() == [[2.0, 0.0]]


def test_rollout_next_observation_at_auto_reset_is_the_terminal_one():
    from eme_nav.env.core import EnvConfig
    from eme_nav.render.camera import CameraConfig
    from eme_nav.sim.simulator import SimConfig

    cfg = EnvConfig(sim=SimConfig(camera=CameraConfig(width=64, height=64)), episode_steps=5)
    envs = ExploreVectorEnv(2, "test", cfg)
    enc = EncoderConfig()
    policy = ActorCritic(enc, 64, 64, 3)
    storage = RolloutStorage(8, 2, (4, 64, 64), 3)
    rollout = Rollout(envs, enc, seed=0, hidden=policy.initial_hidden(2))
    finished, info, _ = rollout.collect(policy, storage, torch.Generator().manual_seed(0))
    assert len(finished) == 2 and storage.truncated[4].all() and not storage.truncated[:4].any()
    # after the end, next_x is the finished episode's last view, x[t+1] the new episode's first
    assert not torch.equal(storage.next_x[4], storage.x[5])
    assert storage.episode_start[5].all() and storage.episode_start[0].all() and not storage.episode_start[1:5].any()
    for t in (0, 1, 2, 3, 5, 6):
        assert torch.equal(storage.next_x[t], storage.x[t + 1])
    # the terminal observation's pose continues the trajectory (within one step of the last pose)
    gap = (storage.next_poses[4, :, :2] - storage.poses[4, :, :2]).norm(dim=1)
    assert (gap <= 0.25 + 1e-5).all()
    assert (storage.bootstrap[4] != 0).all() and (storage.bootstrap[:4] == 0).all()


def test_ppo_update_moves_the_policy_towards_positive_advantages():
    torch.manual_seed(0)
    enc = EncoderConfig(hidden=32)
    policy = ActorCritic(enc, 64, 64, 3)
    t, n = 16, 4
    x = torch.rand(t, n, 4, 64, 64)
    actions = torch.zeros(t, n, dtype=torch.long)  # action 0 was good everywhere
    with torch.no_grad():
        logp, _, values, _ = policy.evaluate(
            x.reshape(-1, 4, 64, 64), torch.zeros(t * n, 0), torch.zeros(t * n), actions.reshape(-1)
        )
    batch = PPOBatch(
        x,
        actions,
        logp.view(t, n),
        values.view(t, n),
        torch.ones(t, n),
        values.view(t, n) + 1.0,
        torch.zeros(t, n, dtype=torch.bool),
        torch.zeros(t, n, 0),
    )
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    cfg = PPOConfig(epochs=4, num_minibatches=4, normalize_advantages=False)
    stats = ppo_update(policy, opt, batch, cfg, clip=0.2)
    with torch.no_grad():
        new_logp, _, _, _ = policy.evaluate(
            x.reshape(-1, 4, 64, 64), torch.zeros(t * n, 0), torch.zeros(t * n), actions.reshape(-1)
        )
    assert new_logp.mean() > logp.mean()
    for key in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "explained_variance"):
        assert np.isfinite(stats[key])
    assert stats["approx_kl"] > 0


def test_advantages_are_normalised_over_the_whole_batch_not_per_minibatch():
    """With one-sample minibatches, per-minibatch normalisation could not normalise at all; over
    the whole batch the update is the same for advantages A and 10 A + 3."""
    t, n = 4, 2
    x = torch.rand(t, n, 4, 64, 64, generator=torch.Generator().manual_seed(0))
    actions = torch.randint(0, 3, (t, n), generator=torch.Generator().manual_seed(1))
    adv = torch.randn(t, n, generator=torch.Generator().manual_seed(2))
    results = []
    for a in (adv, 10 * adv + 3):
        torch.manual_seed(0)
        policy = ActorCritic(EncoderConfig(hidden=16), 64, 64, 3)
        with torch.no_grad():
            logp, _, values, _ = policy.evaluate(
                x.reshape(-1, 4, 64, 64), torch.zeros(t * n, 0), torch.zeros(t * n), actions.reshape(-1)
            )
        batch = PPOBatch(
            x,
            actions,
            logp.view(t, n),
            values.view(t, n),
            a,
            values.view(t, n),
            torch.zeros(t, n, dtype=torch.bool),
            torch.zeros(t, n, 0),
        )
        stats = ppo_update(
            policy,
            torch.optim.SGD(policy.parameters(), lr=0.1),
            batch,
            PPOConfig(epochs=1, num_minibatches=t * n, value_coef=0.0),
            clip=0.2,
            generator=torch.Generator().manual_seed(3),
        )
        results.append((stats, [p.detach().clone() for p in policy.parameters()]))
    (s1, p1), (s2, p2) = results
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(p1, p2))
    assert s1["grad_norm_policy"] == pytest.approx(s2["grad_norm_policy"], rel=1e-4)
    assert s1["grad_norm_value"] == 0.0 and 0 <= s1["grad_clipped"] <= 1 and s1["grad_norm"] > 0


def test_the_bonus_normaliser_restarts_its_running_return_at_episode_ends():
    norm = RewardNormalizer(0.5, 1)
    dones = torch.zeros(4, 1, dtype=torch.bool)
    dones[1] = True
    norm(torch.ones(4, 1), dones)
    assert norm.returns.tolist() == [1.5]  # 1 after the end at step 1, then 1 + 0.5
    kept = RewardNormalizer(0.5, 1)
    kept(torch.ones(4, 1))
    assert kept.returns.tolist() == [1.875]  # without ends: 1, 1.5, 1.75, 1.875


def test_recurrent_policy_replays_the_rollout_and_resets_at_episode_starts():
    torch.manual_seed(0)
    policy = ActorCritic(EncoderConfig(hidden=16), 64, 64, 3, recurrent=True)
    x = torch.rand(5, 2, 4, 64, 64)
    starts = torch.zeros(5, 2, dtype=torch.bool)
    starts[0] = True
    starts[3, 1] = True
    h = policy.initial_hidden(2)
    step_logits = []
    for t in range(5):  # step by step, as in the rollout
        logits, _, h = policy(x[t], h, starts[t])
        step_logits.append(logits)
    replay, _, _ = policy(x.reshape(-1, 4, 64, 64), policy.initial_hidden(2), starts.reshape(-1))
    assert torch.allclose(torch.stack(step_logits).reshape(-1, 3), replay, atol=1e-5)
    fresh, _, _ = policy(x[3, 1:], policy.initial_hidden(1), torch.ones(1, dtype=torch.bool))
    assert torch.allclose(replay.view(5, 2, 3)[3, 1], fresh[0], atol=1e-5)


def test_recurrent_minibatches_are_sequences_replayed_from_the_hidden_state_they_acted_from():
    """Sequences of 4 steps start mid-rollout from the stored state: with no learning, every
    replayed log-probability equals the acting one (ratio 1, KL 0), episode resets included."""
    torch.manual_seed(0)
    policy = ActorCritic(EncoderConfig(hidden=16), 64, 64, 3, recurrent=True)
    t, n = 8, 2
    x = torch.rand(t, n, 4, 64, 64)
    starts = torch.zeros(t, n, dtype=torch.bool)
    starts[0] = True
    starts[5, 0] = True
    hidden, h = torch.zeros(t, n, 16), policy.initial_hidden(n)
    actions, logps = torch.zeros(t, n, dtype=torch.long), torch.zeros(t, n)
    with torch.no_grad():
        for step in range(t):
            hidden[step] = h
            a, lp, _, _, h = policy.act(x[step], h, starts[step], torch.Generator().manual_seed(step))
            actions[step], logps[step] = a, lp
    batch = PPOBatch(x, actions, logps, torch.zeros(t, n), torch.randn(t, n), torch.zeros(t, n), starts, hidden)
    stats = ppo_update(
        policy,
        torch.optim.SGD(policy.parameters(), lr=0.0),
        batch,
        PPOConfig(epochs=1, num_minibatches=4, sequence_length=4),
        clip=0.2,
    )
    assert abs(stats["approx_kl"]) < 1e-7 and stats["clipfrac"] == 0.0
    blocks = __import__("eme_nav.rl.ppo", fromlist=["_minibatches"])._minibatches(True, t, n, 4, 4, torch.Generator())
    assert sorted(torch.cat([b.reshape(-1) for b in blocks]).tolist()) == list(range(t * n))  # every step once
    assert all(b.shape == (4, 1) and (b[1:] - b[:-1] == n).all() for b in blocks)  # consecutive steps of one env


def test_running_statistics_merge_like_one_pass():
    rng = np.random.default_rng(0)
    a, b = rng.normal(2, 3, 500), rng.normal(-1, 1, 300)
    rms = RunningMeanStd()
    rms.update(a)
    rms.update(b)
    both = np.concatenate([a, b])
    assert rms.mean == pytest.approx(both.mean(), abs=1e-3) and rms.var == pytest.approx(both.var(), rel=1e-3)
    norm = RewardNormalizer(0.99, 2)
    out = norm(torch.ones(10, 2) * 5.0)
    assert torch.isfinite(out).all() and (out > 0).all()


def test_bad_ppo_and_train_configs():
    with pytest.raises(ConfigError, match="clip"):
        PPOConfig(clip=0)
    with pytest.raises(ConfigError, match=r"--lr = -1.0 is out of range: it must be a finite number > 0"):
        PPOConfig(lr=-1.0)
    with pytest.raises(ConfigError, match="--lr"):
        PPOConfig(lr=float("nan"))
    with pytest.raises(ConfigError, match="'curiosity' is not one of none, eme"):
        TrainConfig(bonus=BonusSettings(name="curiosity"))
    with pytest.raises(ConfigError, match=r"less than one rollout \(8 envs x 128 steps = 1024\)") as exc:
        TrainConfig(run=RunSettings(total_steps=10))
    assert exc.value.field == "total_steps"  # the command line names the flag that sets it (below)
    with pytest.raises(ConfigError, match="must be >= 1, got 0") as exc:
        TrainConfig(env=EnvSettings(num_envs=0))
    assert exc.value.field == "num_envs"
    with pytest.raises(ConfigError, match="must be >= 1, got 0") as exc:
        TrainConfig(run=RunSettings(checkpoint_every=0))
    assert exc.value.field == "checkpoint_every"
    with pytest.raises(ConfigError, match="1000 is more than the 256 steps .* at most 256") as exc:
        TrainConfig(env=EnvSettings(num_envs=2), ppo=PPOConfig(num_minibatches=1000))
    assert exc.value.field == "num_minibatches"


@pytest.mark.parametrize(
    ("flags", "says"),
    [
        (["--envs", "0"], "--envs must be >= 1, got 0"),
        (["--checkpoint-every", "0"], "--checkpoint-every must be >= 1, got 0"),
        (["--total-steps", "10"], "--total-steps 10 is less than one rollout (8 envs x 128 steps = 1024)"),
        (["--envs", "2", "--minibatches", "1000"], "--minibatches 1000 is more than the 256 steps of a rollout"),
        (["--resolution", "32"], "--resolution must be an integer >= 36 pixels"),
        (["--lr", "-1"], "--lr = -1.0 is out of range"),
    ],
)
def test_a_bad_training_setting_is_one_line_naming_its_flag_before_anything_is_written(tmp_path, capsys, flags, says):
    from eme_nav.cli import main

    assert main(["train", *flags, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"eme-nav: error: {says}") and err.count("\n") == 1, err
    assert not (tmp_path / "run").exists()


def test_obs_to_tensor_scales_and_orders_channels():
    obs = {
        "rgb": np.full((2, 4, 4, 3), 255, np.uint8),
        "depth": np.full((2, 4, 4, 1), 20.0, np.float32),
        "category": np.full((2, 4, 4, 1), 3, np.int32),
    }
    x = obs_to_tensor(obs, EncoderConfig(semantic=True, semantic_channels=4))
    assert x.shape == (2, 3 + 1 + 4, 4, 4)
    assert torch.all(x[:, :3] == 1) and torch.all(x[:, 3] == 1)  # depth clipped at max_depth
    assert torch.all(x[:, 4 + 3] == 1) and torch.all(x[:, 4:7] == 0)


def test_ppo_update_flops_count_every_epoch_and_minibatch_forward_and_backward():
    from dataclasses import replace

    from torch.utils.flop_counter import FlopCounterMode

    from eme_nav.jobs.bench_train import ppo_update_flops
    from eme_nav.training.train import build_policy

    config = TrainConfig(
        env=EnvSettings(num_envs=2),
        policy=PolicySettings(recurrent=False),
        ppo=PPOConfig(num_steps=16, num_minibatches=4),
    )
    flops = ppo_update_flops(config, 3)
    assert ppo_update_flops(replace(config, ppo=replace(config.ppo, epochs=4)), 3) == 2 * flops
    policy = build_policy(config, 3)
    with FlopCounterMode(display=False) as forward:  # one forward pass over the whole rollout
        with torch.no_grad():
            policy(torch.zeros(32, 4, 64, 64), policy.initial_hidden(32), torch.zeros(32, dtype=torch.bool))
    per_epoch = flops / config.ppo.epochs
    assert 2 * forward.get_total_flops() < per_epoch < 3.1 * forward.get_total_flops()  # backward ~2x forward


def test_a_rollout_cut_short_keeps_its_steps_and_the_next_one_goes_on():
    """DD-PPO's preemption ends a rollout early: the storage says how many steps it holds, the
    filled part is a view of them, and the next rollout continues the same episodes."""
    from eme_nav.env.core import EnvConfig
    from eme_nav.render.camera import CameraConfig
    from eme_nav.sim.simulator import SimConfig

    envs = ExploreVectorEnv(
        2, "test", EnvConfig(sim=SimConfig(camera=CameraConfig(width=64, height=64)), episode_steps=50)
    )
    enc = EncoderConfig()
    policy = ActorCritic(enc, 64, 64, 3)
    storage = RolloutStorage(8, 2, (4, 64, 64), 3)
    rollout = Rollout(envs, enc, seed=0, hidden=policy.initial_hidden(2))
    gen = torch.Generator().manual_seed(0)
    asked = []
    rollout.collect(policy, storage, gen, stop=lambda steps: asked.append(steps) or steps == 3)
    assert storage.steps == 3 and asked == [1, 2, 3]
    filled = storage.filled()
    assert filled.num_steps == 3 and filled.x.shape[:2] == (3, 2) and filled.hidden.shape[0] == 3
    assert filled.x.data_ptr() == storage.x.data_ptr()  # views, not copies
    moved = filled.transitions()
    assert moved.shape == (3, 2) and moved.planned_transitions == 16
    assert moved.own_successors()[-1].all()  # the last kept step's successor is its own next_x
    last = storage.next_x[2].clone()
    rollout.collect(policy, storage, gen)
    assert storage.steps == 8 and storage.filled() is storage
    assert torch.equal(storage.x[0], last) and not storage.episode_start[0].any()  # the same episodes go on


def test_the_preemption_floor_keeps_the_minibatch_count_of_a_full_rollout():
    from eme_nav.rl.ppo import _minibatches, minibatch_floor

    for recurrent, cfg, n in [
        (False, PPOConfig(num_steps=16, num_minibatches=16), 1),
        (False, PPOConfig(num_steps=128, num_minibatches=4), 8),
        (True, PPOConfig(num_steps=128, num_minibatches=16, sequence_length=16), 4),
        (True, PPOConfig(num_steps=64, num_minibatches=2, sequence_length=32), 1),
    ]:
        floor = minibatch_floor(cfg, n, recurrent)
        length = cfg.sequence_length if recurrent else 1
        count = lambda t: len(_minibatches(recurrent, t, n, length if recurrent else t, cfg.num_minibatches, None))
        assert count(floor) == count(cfg.num_steps), (recurrent, cfg, n)
        if floor > length:
            assert count(floor - length) < count(cfg.num_steps)  # the floor is the fewest steps that keep it
    # a sequence length that does not divide the rollout: it is never cut
    assert minibatch_floor(PPOConfig(num_steps=20, sequence_length=16), 8, True) == 20


def test_recurrent_replay_with_episode_starts_at_most_steps_equals_the_step_by_step_pass():
    """A goal task's early STOPs start episodes nearly every step: the packed replay gives each step's
    features and the final state the rollout's step-by-step pass gives, gradients included."""
    torch.manual_seed(0)
    policy = ActorCritic(EncoderConfig(hidden=16), 64, 64, 3, recurrent=True)
    t, n = 12, 3
    x = torch.rand(t, n, 4, 64, 64)
    starts = torch.rand(t, n) < 0.4
    starts[0, 0] = False  # the first env's first piece goes on from the given state
    hidden = torch.randn(n, 16)
    h, step_logits = hidden, []
    for k in range(t):
        logits, _, h = policy(x[k], h, starts[k])
        step_logits.append(logits)
    step_logits = torch.stack(step_logits).reshape(-1, 3)
    (grad_steps,) = torch.autograd.grad(step_logits.square().sum(), policy.gru.weight_hh_l0)
    replay, _, h_replay = policy(x.reshape(-1, 4, 64, 64), hidden, starts.reshape(-1))
    (grad_replay,) = torch.autograd.grad(replay.square().sum(), policy.gru.weight_hh_l0)
    assert starts[1:].any(0).all()  # every env starts an episode inside the stretch
    assert torch.allclose(step_logits, replay, atol=1e-5) and torch.allclose(h, h_replay, atol=1e-5)
    assert torch.allclose(grad_steps, grad_replay, atol=1e-4)
