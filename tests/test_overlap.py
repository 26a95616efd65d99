"""--overlap: the next rollout collected beside the update by the policy as it was before it (a one-update lag),
into a second storage, with its own action draws; the run trains, logs and resumes as one in turn does."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from test_train import HOUSE, ONE_THREAD, ROLLOUT, tiny

from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError
from eme_nav.rl.hardware import Hardware, place
from eme_nav.rl.storage import RolloutStorage
from eme_nav.training.config import DistributedSettings, TrainConfig
from eme_nav.training.rollout import Rollout, Rollouts
from eme_nav.training.run_folder import read_metrics
from eme_nav.training.train import _learner_threads, build_policy, encoder_config, train


def _rollouts(config: TrainConfig, overlap: bool) -> tuple[Rollouts, torch.nn.Module]:
    envs = ExploreVectorEnv(config.env.num_envs, HOUSE, config.env_config())
    torch.manual_seed(0)
    policy = place(build_policy(config, 3), torch.device("cpu"))
    rollout = Rollout(envs, encoder_config(config), 0, hidden=policy.initial_hidden(config.env.num_envs))
    res = config.env.resolution

    def storage() -> RolloutStorage:
        return RolloutStorage(config.ppo.num_steps, config.env.num_envs, (4, res, res), 3, policy.hidden_size)

    return Rollouts(rollout, policy, storage, torch.Generator().manual_seed(1), 1, overlap), policy


def _logprobs(policy, filled) -> torch.Tensor:
    """The log-probabilities ``policy`` gives the rollout's actions (feed-forward: no hidden state)."""
    t = filled.transitions()
    with torch.no_grad():
        logp, _, _, _ = policy.evaluate(filled.x.flatten(0, 1), policy.initial_hidden(0), t.episode_start.flatten(),
                                        t.actions.flatten())  # fmt: skip
    return logp.view(filled.num_steps, -1)


def test_the_next_rollout_acts_with_the_policy_from_before_the_update_into_the_other_storage():
    config = tiny("none", 3)
    rollouts, policy = _rollouts(config, overlap=True)
    first, *_ = rollouts.take(stop=lambda steps: False)
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    rollouts.start_next(policy)
    assert rollouts.beside
    with torch.no_grad():  # the update, while the next rollout is collected
        for p in policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
    second, _, _, _, times = rollouts.take(stop=lambda steps: False)
    assert not rollouts.beside and times["rollout_s"] > 0 and "cpu_rollout_s" not in times
    assert second.x.data_ptr() != first.x.data_ptr()  # the storage learned from was not written meanwhile
    stale = place(build_policy(config, 3), torch.device("cpu"))
    stale.load_state_dict(before)
    # the second rollout's stored log-probabilities are the acting policy's (before the update), not the updated one's
    torch.testing.assert_close(second.logprobs, _logprobs(stale, second), atol=1e-5, rtol=1e-4)
    assert not torch.allclose(second.logprobs, _logprobs(policy, second), atol=1e-3)
    rollouts.start_next(policy)
    rollouts.abandon()  # a run that stops: the rollout in flight ends and is dropped
    assert not rollouts.beside


def test_with_the_policy_unchanged_an_overlapped_rollout_is_the_rollout_in_turn():
    """The GRU policy, three rollouts: beside an update that changes nothing, the thread collects exactly what
    the rollouts in turn collect (the same actions, states, hidden states and V(last obs))."""
    config = tiny("none", 3, recurrent=True)
    seen = {}
    for overlap in (False, True):
        rollouts, policy = _rollouts(config, overlap=overlap)
        seen[overlap] = []
        for _ in range(3):
            filled, finished, _, last_value, _ = rollouts.take(stop=lambda steps: False)
            fields = ("x", "actions", "logprobs", "values", "logits", "hidden", "rewards", "episode_start", "next_x")
            seen[overlap].append({**{k: getattr(filled, k).clone() for k in fields}, "last_value": last_value.clone(),
                                  "finished": finished})  # fmt: skip
            rollouts.start_next(policy)
        rollouts.abandon()
    for turn, beside in zip(seen[False], seen[True]):
        np.testing.assert_equal(turn["finished"], beside["finished"])  # NaN (no success on exploration) equal
        for k in turn:
            if k != "finished":
                torch.testing.assert_close(beside[k], turn[k], rtol=0, atol=0, msg=k)
    assert seen[False][0]["hidden"].abs().sum() > 0 and seen[False][0]["episode_start"].any()


def test_in_turn_the_rollout_acts_with_the_learners_own_policy():
    rollouts, policy = _rollouts(tiny("none", 2), overlap=False)
    assert rollouts.acting is policy
    rollouts.take(stop=lambda steps: False)
    rollouts.start_next(policy)  # nothing to start: the next rollout is collected when it is taken
    assert not rollouts.beside


def test_the_learner_has_the_rollouts_cores_back_for_the_phases_after_it_ended():
    """Each phase asks for its threads as it starts: beside a running rollout they leave its thread's core, after
    it they may take it (the automatic count; one core less busy means one thread more, up to the machine's)."""
    rollouts, policy = _rollouts(tiny("none", 2), overlap=True)
    rollouts.take(stop=lambda steps: False)
    auto = Hardware(device="cpu", rollout_threads=1)
    rollouts.start_next(policy)
    assert rollouts.collecting  # 32 steps of ray casting: still running when asked
    assert _learner_threads(0.0, rollouts, auto) == auto.learner_threads(busy_elsewhere=1.0)
    while rollouts.collecting:
        time.sleep(0.005)
    assert rollouts.beside  # started beside this update, though it has ended: its CPU time is not apart
    assert _learner_threads(0.0, rollouts, auto) == auto.learner_threads(busy_elsewhere=0.0)
    assert _learner_threads(0.0, rollouts, ONE_THREAD) == 1  # a fixed count stays fixed
    rollouts.take(stop=lambda steps: False)
    assert not rollouts.beside and not rollouts.collecting


def test_an_overlapped_run_trains_logs_and_resumes(tmp_path):
    config = tiny("noveld", 3, run={"overlap": True})
    run = tmp_path / "run"
    short = TrainConfig(env=config.env, policy=config.policy, ppo=config.ppo, bonus=config.bonus,
                        run=type(config.run)(total_steps=2 * ROLLOUT, overlap=True))  # fmt: skip
    train(short, run, progress=False, hardware=ONE_THREAD)
    train(config, run, resume=True, progress=False, hardware=ONE_THREAD)
    rows = read_metrics(run)
    assert [int(r["update"]) for r in rows] == [1, 2, 3] and int(rows[-1]["global_step"]) == 3 * ROLLOUT
    assert all(float(r["time_rollout_s"]) > 0 and 0 < float(r["cores_busy"]) <= 1.05 for r in rows)
    assert all(int(r["torch_threads"]) == int(r["torch_threads_bonus_update"]) == 1 for r in rows)
    # where the rollout and the learning shared the time only the whole update's share of busy cores is measured;
    # the resumed run's one update (its last) ran its rollout and its learning in turn
    assert all(r["cores_busy_learn"] == "nan" and r["cores_busy_rollout"] == "nan" for r in rows[:2])
    assert float(rows[2]["cores_busy_learn"]) > 0 and float(rows[2]["cores_busy_rollout"]) > 0


def test_overlap_is_refused_under_dd_ppo():
    with pytest.raises(ConfigError, match="overlap is for one process"):
        TrainConfig(run=tiny("none", 2, run={"overlap": True}).run, distributed=DistributedSettings(ranks=2))
