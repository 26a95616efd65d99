"""Real training runs on tiny budgets: outputs, kill-and-resume, run folders old and new, ``--config``, evaluation.

Every bonus's own contract (shapes, determinism, checkpoints, ranks, cut rollouts) is checked on
synthetic rollouts in tests/test_bonus_contract.py; here two methods train end to end, once each
for the module (:func:`runs`), and the tests that need a trained run read those, or copy one first
when they change it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch

import eme_nav.training.train as train_module
from eme_nav.bonus.registry import make_bonus
from eme_nav.cli import build_parser, main
from eme_nav.cli.train import config_from_args
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError
from eme_nav.rl.hardware import Hardware
from eme_nav.rl.ppo import PPOConfig
from eme_nav.rl.storage import RolloutStorage
from eme_nav.scene.catalog import list_scenes
from eme_nav.training.config import BonusSettings, EnvSettings, EvalSettings, PolicySettings, RunSettings, TrainConfig
from eme_nav.training.evaluate import PolicyAgent, evaluate
from eme_nav.training.rollout import Rollout
from eme_nav.training.run_folder import load_checkpoint, parameter_digest, read_metrics, save_atomic
from eme_nav.training.train import bonus_spec, build_policy, encoder_config, train

HOUSE, TEST_HOUSE = "scenes/train/train_000", "scenes/test/test_000"
ROLLOUT = 2 * 16  # steps per update: 2 envs x 16 steps
ONE_THREAD = Hardware(device="cpu", torch_threads=1)  # bit-identical reruns whatever else runs on the machine
TIMING = (
    "sps",
    "torch_threads",
    "torch_threads_bonus_update",
    "cores_busy",
    "cores_busy_rollout",
    "cores_busy_learn",
)  # how fast, not what was learned


def tiny(method: str, updates: int, recurrent: bool = False, env=None, bonus=None, run=None) -> TrainConfig:
    """A run of ``updates`` updates of 2 envs x 16 steps on one house, 24-step episodes."""
    return TrainConfig(
        env=EnvSettings(scenes=HOUSE, num_envs=2, episode_steps=24, **(env or {})),
        policy=PolicySettings(recurrent=recurrent),
        ppo=PPOConfig(num_steps=16, num_minibatches=2),
        bonus=BonusSettings(name=method, **(bonus or {})),
        run=RunSettings(total_steps=updates * ROLLOUT, **(run or {})),
    )


# EME on the default policy (the GRU) with options and kept checkpoints; NovelD on the feed-forward one
RUNS = {
    "eme": tiny(
        "eme", 4, recurrent=True, bonus={"options": {"updates": 3, "replay": 64}}, run={"keep_checkpoints": (1, 3)}
    ),
    "noveld": tiny("noveld", 3),
}
TINY_FLAGS = ["--scenes", HOUSE, "--envs", "2", "--rollout-steps", "16", "--minibatches", "2", "--episode-steps", "24"]


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*"))
            if p.is_file()}  # fmt: skip


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """The module's two trained runs, read-only: a test that changes a run copies it (:func:`copy_run`),
    and the teardown checks that none was changed."""
    folders = {}
    for method, config in RUNS.items():
        folders[method] = tmp_path_factory.mktemp(method)
        train(config, folders[method], progress=False, hardware=ONE_THREAD)
    before = {method: _digest(folder) for method, folder in folders.items()}
    yield folders
    assert {method: _digest(folder) for method, folder in folders.items()} == before, "a test changed a shared run"


def copy_run(run: Path, to: Path) -> Path:
    shutil.copytree(run, to)
    return to


def learned(rows: list[dict]) -> list[dict]:
    """metrics.csv's rows without the columns that measure speed."""
    return [{k: v for k, v in r.items() if k not in TIMING and not k.startswith("time_")} for r in rows]


# ----------------------------------------------------------------------------- end to end


@pytest.mark.parametrize("method", RUNS)
def test_eme_and_noveld_train_end_to_end_and_the_checkpoint_holds_what_was_trained(runs, method):
    run, config = runs[method], RUNS[method]
    assert (run / "config.json").is_file() and any((run / "tb").iterdir())
    rows = read_metrics(run)
    n = config.num_updates
    assert [int(r["update"]) for r in rows] == list(range(1, n + 1))
    assert [int(r["global_step"]) for r in rows] == [ROLLOUT * k for k in range(1, n + 1)]
    assert [int(r["episodes"]) for r in rows] == [0, 2, 2, 0][:n]  # both envs' 24-step episodes end at steps 24, 48
    for key in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "explained_variance", "grad_norm",
                "coverage_now", "bonus_raw_mean", "bonus_reward_mean"):  # fmt: skip
        assert all(abs(float(r[key])) < 1e6 for r in rows), key  # present and finite
    # the bonus is normalised by default: what reaches the reward is not the raw bonus times its coefficient 1
    assert all(float(r["bonus_reward_mean"]) != pytest.approx(float(r["bonus_raw_mean"]), rel=0.05) for r in rows)

    state = load_checkpoint(run / "ckpt.pt")
    assert state["update"] == n and state["global_step"] == n * ROLLOUT
    assert TrainConfig.from_json(state["config"]) == config
    assert TrainConfig.from_json(json.loads((run / "config.json").read_text())) == config
    num_actions = state["num_actions"]
    policy, bonus = build_policy(config, num_actions), make_bonus(method, bonus_spec(config, num_actions))
    fresh_policy = [p.detach().clone() for p in policy.parameters()]
    fresh_bonus = [p.detach().clone() for p in bonus.parameters() if p.requires_grad]
    policy.load_state_dict(state["policy"])
    bonus.load_state_dict(state["bonus"])
    assert parameter_digest(policy, bonus) == state["parameter_digest"]
    # both the policy and the bonus trained, from the run's seed
    assert any(not torch.equal(a, b) for a, b in zip(fresh_policy, policy.parameters()))
    trained = [p for p in bonus.parameters() if p.requires_grad]
    assert fresh_bonus and any(not torch.equal(a, b) for a, b in zip(fresh_bonus, trained))


def test_kept_checkpoints_the_bonus_options_and_the_logged_diagnostics(runs):
    run = runs["eme"]
    assert sorted(p.name for p in run.glob("ckpt_u*.pt")) == ["ckpt_u00001.pt", "ckpt_u00003.pt"]
    kept, final = load_checkpoint(run / "ckpt_u00003.pt"), load_checkpoint(run / "ckpt.pt")
    assert (kept["update"], kept["global_step"]) == (3, 3 * ROLLOUT)
    assert any(not torch.equal(kept["policy"][k], final["policy"][k]) for k in final["policy"])  # a copy of then
    assert not list(run.glob("bonus_bulky_u*.pt"))  # the replay buffer's file goes once the run is complete
    rows = read_metrics(run)
    assert [int(r["bonus_replay"]) for r in rows] == [32, 64, 64, 64]  # --bonus-option replay=64: two rollouts
    for key in ("grad_clipped", "grad_norm_policy", "grad_norm_value", "bonus_turn_vs_forward", "bonus_turn",
                "bonus_forward_free", "bonus_forward_partial", "bonus_forward_blocked", "forward_free_share",
                "bonus_scale_above_one",
                "bonus_scale_mean", "bonus_scale_max", "bonus_d_E_drift", "bonus_kl", "bonus_bootstrap",
                "bonus_reward_gap", "bonus_metric_loss"):  # fmt: skip
        assert key in rows[0], key
    assert float(rows[0]["grad_norm_policy"]) > 0 and float(rows[0]["grad_norm_value"]) > 0
    assert all(1 <= float(r["bonus_scale_mean"]) <= float(r["bonus_scale_max"]) <= 30 for r in rows)  # EME's M
    with pytest.raises(ConfigError, match=r"--bonus-option updates: not a setting of bonus 'rnd'"):
        TrainConfig(bonus=BonusSettings(name="rnd", options={"updates": 3}))
    with pytest.raises(ConfigError, match=r"--bonus-option update: not a setting of bonus 'eme'.*options are.*updates"):
        TrainConfig(bonus=BonusSettings(name="eme", options={"update": 3}))
    with pytest.raises(ConfigError, match="updates >= 1"):
        TrainConfig(bonus=BonusSettings(name="eme", options={"updates": 0}))


def test_a_recurrent_rollout_keeps_the_acting_policys_logits_for_emes_kl():
    """Eq. 9's KL compares pi at two states; with a GRU, pi(s_t) depends on the hidden state the agent
    acted from, so the bonus must get the logits stored while acting, not a zero-state recomputation."""
    cfg = tiny("eme", 1, recurrent=True)
    envs = ExploreVectorEnv(cfg.env.num_envs, list_scenes(cfg.env.scenes), cfg.env_config())
    num_actions = int(envs.single_action_space.n)
    policy = build_policy(cfg, num_actions)
    enc, res, n = encoder_config(cfg), cfg.env.resolution, cfg.env.num_envs
    storage = RolloutStorage(16, n, (enc.channels, res, res), num_actions, policy.hidden_size)
    Rollout(envs, enc, seed=0, hidden=policy.initial_hidden(n)).collect(
        policy, storage, torch.Generator().manual_seed(0)
    )
    t = storage.steps - 1  # inside the first 24-step episode: the GRU has carried 15 steps
    assert not storage.episode_start[t].any() and storage.hidden[t].abs().sum() > 0
    with torch.no_grad():
        acting, _, _ = policy(storage.x[t], storage.hidden[t], storage.episode_start[t])
        from_zero, _, _ = policy(storage.x[t], policy.initial_hidden(n), storage.episode_start[t])
    assert torch.allclose(storage.logits[t], acting, atol=1e-5)
    assert (storage.logits[t] - from_zero).abs().max() > 1e-4
    assert torch.equal(storage.transitions().logits, storage.logits)
    envs.close()


# ----------------------------------------------------------------------------- the run folder


def test_a_killed_run_resumes_without_loss_or_duplication(tmp_path):
    run = tmp_path / "run"
    args = ["train", "--bonus", "eme", *TINY_FLAGS, "--total-steps", str(8 * ROLLOUT), "--seed", "3",
            "--checkpoint-every", "2", "--torch-threads", "1", "--quiet", "--out", str(run)]  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "eme_nav", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:  # killed between checkpoints: 3 updates logged, 2 saved
        if (run / "metrics.csv").exists() and len(read_metrics(run)) >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    logged = read_metrics(run)
    saved = load_checkpoint(run / "ckpt.pt")["update"]
    assert len(logged) >= 3 and 2 <= saved <= len(logged) and saved < 8, (saved, len(logged))
    assert main([*args, "--resume"]) == 0
    final = read_metrics(run)
    assert [int(r["update"]) for r in final] == list(range(1, 9))
    assert [int(r["global_step"]) for r in final] == [ROLLOUT * k for k in range(1, 9)]
    assert final[:saved] == logged[:saved]  # the rows up to the checkpoint are the original ones, as they were
    # EME's replay buffer D_tau came back from its file beside the checkpoint (it grows by a rollout an update)
    assert [int(r["bonus_replay"]) for r in final] == [ROLLOUT * k for k in range(1, 9)]
    assert not list(run.glob("bonus_bulky_u*.pt"))  # dropped once the run is complete
    assert load_checkpoint(run / "ckpt.pt")["update"] == 8


def test_a_run_folder_is_never_overwritten_silently_and_a_run_can_be_extended(runs, tmp_path):
    run, config = copy_run(runs["noveld"], tmp_path / "run"), RUNS["noveld"]
    with pytest.raises(ConfigError, match=r"run\.seed differ from .*only --total-steps may grow"):
        train(replace(config, run=replace(config.run, seed=9)), run, resume=True, progress=False)
    with pytest.raises(ConfigError, match="already holds a training run .*--resume, or replace it with --overwrite"):
        train(config, run, progress=False)
    before = read_metrics(run)
    # extended by one update, with the data root named differently (a dataset may move between sessions)
    longer = replace(config, env=replace(config.env, data_root=str(tmp_path)), run=replace(config.run, total_steps=128))
    train(longer, run, resume=True, progress=False, hardware=ONE_THREAD)
    after = read_metrics(run)
    assert [int(r["update"]) for r in after] == [1, 2, 3, 4] and after[:3] == before
    assert float(after[3]["clip"]) == pytest.approx(0.2 * (1 - 3 / 4))  # the clip's decay spread over the new length
    with pytest.raises(ConfigError, match=r"run\.total_steps differ"):  # shrinking is not extending
        train(config, run, resume=True, progress=False)
    (run / "ckpt_u00001.pt").write_bytes(b"stale")
    one = replace(config, run=replace(config.run, total_steps=ROLLOUT))
    train(one, run, progress=False, overwrite=True, hardware=ONE_THREAD)
    rows = read_metrics(run)
    assert [int(r["update"]) for r in rows] == [1] and not (run / "ckpt_u00001.pt").exists()
    assert learned(rows) == learned(before[:1])  # started afresh from the seed, not from the old checkpoint
    assert len(list((run / "tb").iterdir())) == 1  # the old run's TensorBoard file went with it


def test_ctrl_c_checkpoints_the_finished_update_and_prints_the_resume_command(tmp_path):
    run = tmp_path / "run"
    args = ["train", "--bonus", "none", *TINY_FLAGS, "--feed-forward", "--total-steps", str(40 * ROLLOUT),
            "--checkpoint-every", "100", "--torch-threads", "1", "--quiet", "--out", str(run)]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "eme_nav", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    deadline = time.time() + 240
    while time.time() < deadline and not ((run / "metrics.csv").exists() and len(read_metrics(run)) >= 2):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 130, err
    saved = load_checkpoint(run / "ckpt.pt")
    assert saved["update"] == len(read_metrics(run)) < 40  # the update in flight finished and was checkpointed
    assert "interrupted after update" in err and f"eme-nav {' '.join(args)} --resume" in err and "Traceback" not in err


# ----------------------------------------------------------------------------- run folders written before the groups

# a run folder's config.json (and its checkpoint's "config") as eme-nav wrote them before the settings were
# grouped: one flat list of fields; here the settings of RUNS["noveld"]
OLD_FLAT = {
    "scenes": HOUSE,
    "data_root": None,
    "bonus": "noveld",
    "total_steps": 96,
    "num_envs": 2,
    "seed": 0,
    "resolution": 64,
    "semantic": False,
    "recurrent": False,
    "reward": "none",
    "bonus_coef": None,
    "normalize_bonus": True,
    "max_scale": 30.0,
    "bonus_options": {},
    "episode_steps": 24,
    "noisy_tv": False,
    "checkpoint_every": 10,
    "keep_checkpoints": [],
    "preload_scenes": True,
    "ranks": 1,
    "sync_frac": 0.0,
    "ppo": {
        "num_steps": 16,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip": 0.2,
        "linear_clip_decay": True,
        "epochs": 2,
        "num_minibatches": 2,
        "value_coef": 0.5,
        "entropy_coef": 5e-05,
        "lr": 7e-05,
        "eps": 1e-05,
        "max_grad_norm": 0.8,
        "clip_value_loss": True,
        "sequence_length": 16,
        "normalize_advantages": True,
    },
}


def _old_run(runs, to: Path, flat: dict) -> Path:
    """The NovelD run as a run folder written before the groups: flat config.json and checkpoint config."""
    run = copy_run(runs["noveld"], to)
    (run / "config.json").write_text(json.dumps({**flat, "hardware": {"device": "cpu", "torch_threads": 1}}))
    save_atomic({**load_checkpoint(run / "ckpt.pt"), "config": flat}, run / "ckpt.pt")
    return run


def test_a_flat_config_is_migrated_field_by_field():
    assert TrainConfig.from_json(OLD_FLAT) == RUNS["noveld"]
    assert TrainConfig.from_json({**OLD_FLAT, "hardware": {"device": "cuda"}}) == RUNS["noveld"]
    eme = TrainConfig.from_json({**OLD_FLAT, "bonus": "eme", "max_scale": 20.0, "bonus_options": {"updates": 3}})
    assert eme.bonus == BonusSettings(name="eme", options={"max_scale": 20.0, "updates": 3})  # M is an option now
    assert TrainConfig.from_json({**OLD_FLAT, "recurrent": True}).policy.recurrent
    others = {"data_root": "/data", "semantic": True, "reward": "coverage", "bonus_coef": 0.1,
              "normalize_bonus": False, "noisy_tv": True, "keep_checkpoints": [1, 2], "sync_frac": 0.5}  # fmt: skip
    moved = TrainConfig.from_json({**OLD_FLAT, **others})
    assert (moved.env.data_root, moved.env.semantic, moved.env.reward, moved.env.noisy_tv) == (
        "/data",
        True,
        "coverage",
        True,
    )
    assert (moved.bonus.coef, moved.bonus.normalize) == (0.1, False)
    assert moved.run.keep_checkpoints == (1, 2) and moved.distributed.sync_frac == 0.5
    # a flat config without the field has the flat layout's default policy, the feed-forward one
    assert not TrainConfig.from_json({k: v for k, v in OLD_FLAT.items() if k != "recurrent"}).policy.recurrent
    with pytest.raises(ConfigError, match="setting 'frame_skip' of a saved config is unknown to this version"):
        TrainConfig.from_json({**OLD_FLAT, "frame_skip": 4})


def test_a_flat_config_of_another_bonus_with_emes_m_set_still_loads():
    assert TrainConfig.from_json({**OLD_FLAT, "max_scale": 20.0}) == RUNS["noveld"]


def test_a_run_folder_written_before_the_groups_evaluates_and_resumes(runs, tmp_path, capsys):
    run = _old_run(runs, tmp_path / "old", OLD_FLAT)
    assert PolicyAgent(run).config == RUNS["noveld"]  # the checkpoint's own flat config is read too
    assert main(["eval", "--checkpoint", str(run), "--scenes", TEST_HOUSE, "--episodes", "1", "--episode-steps", "8",
                 "--json", "--quiet"]) == 0  # fmt: skip
    assert 0 < json.loads(capsys.readouterr().out)["overall"]["coverage"]["mean"] <= 1
    before = read_metrics(run)
    # `--resume` starts from the run's own (flat) config.json; a larger budget extends it by one update
    assert (
        main(["train", "--out", str(run), "--resume", "--total-steps", "128", "--torch-threads", "1", "--quiet"]) == 0
    )
    after = read_metrics(run)
    assert [int(r["update"]) for r in after] == [1, 2, 3, 4] and after[:3] == before
    extended = replace(RUNS["noveld"], run=replace(RUNS["noveld"].run, total_steps=128))
    saved = json.loads((run / "config.json").read_text())
    assert "env" in saved and TrainConfig.from_json(saved) == extended  # rewritten in today's layout


def test_an_old_run_with_a_setting_this_version_does_not_know_is_refused_in_one_line(runs, tmp_path, capsys):
    run = _old_run(runs, tmp_path / "old", {**OLD_FLAT, "frame_skip": 4})
    assert main(["eval", "--checkpoint", str(run), "--scenes", TEST_HOUSE, "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{run / 'ckpt.pt'}" in err and "'frame_skip'" in err and "unknown to this version" in err, err
    assert "not an eme-nav checkpoint" not in err and len(err.strip().splitlines()) == 1
    assert main(["train", "--out", str(run), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "'frame_skip'" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- --config


TINY_YAML = f"""\
# a run's settings, in config.json's structure; flags given beside --config override them
env:
  scenes: {HOUSE}
  num_envs: 2
  episode_steps: 24
policy:
  recurrent: false
ppo:
  num_steps: 16
  num_minibatches: 2
bonus:
  name: rnd
  coef: 0.5
run:
  total_steps: 64
  seed: 4
"""


def test_train_starts_from_a_yaml_file_or_a_run_folder_and_typed_flags_override_it(tmp_path, capsys):
    (tmp_path / "tiny.yaml").write_text(TINY_YAML)
    first = tmp_path / "first"
    assert main(["train", "--config", str(tmp_path / "tiny.yaml"), "--seed", "2", "--raw-bonus", "--torch-threads", "1",
                 "--quiet", "--out", str(first)]) == 0  # fmt: skip
    expected = TrainConfig(
        env=EnvSettings(scenes=HOUSE, num_envs=2, episode_steps=24),
        policy=PolicySettings(recurrent=False),
        ppo=PPOConfig(num_steps=16, num_minibatches=2),
        bonus=BonusSettings(name="rnd", coef=0.5, normalize=False),
        run=RunSettings(total_steps=64, seed=2),
    )
    assert TrainConfig.from_json(json.loads((first / "config.json").read_text())) == expected
    rows = read_metrics(first)
    assert len(rows) == 2
    for row in rows:  # --raw-bonus with the file's coefficient: the bonus as computed, times 0.5, reaches the reward
        assert float(row["bonus_reward_mean"]) == pytest.approx(0.5 * float(row["bonus_raw_mean"]), rel=1e-3, abs=1e-6)

    # a run folder's config.json re-runs as it is: the same settings learn the same, at one torch thread
    again = tmp_path / "again"
    assert main(["train", "--config", str(first), "--torch-threads", "1", "--quiet", "--out", str(again)]) == 0
    assert TrainConfig.from_json(json.loads((again / "config.json").read_text())) == expected
    assert learned(read_metrics(again)) == learned(rows)
    a, b = load_checkpoint(first / "ckpt.pt"), load_checkpoint(again / "ckpt.pt")
    assert a["parameter_digest"] == b["parameter_digest"]

    # typed flags override a run folder as they do a file, the bonus's options merged into its own
    args = build_parser().parse_args(["train", "--config", str(first), "--envs", "4", "--bonus-option", "lr=0.001",
                                      "--out", str(tmp_path / "x")])  # fmt: skip
    assert config_from_args(args) == replace(
        expected, env=replace(expected.env, num_envs=4), bonus=replace(expected.bonus, options={"lr": 0.001})
    )
    # a file that names an unknown setting, or none at all, is refused before anything is written
    (tmp_path / "typo.yaml").write_text(TINY_YAML.replace("num_envs", "num_env"))
    capsys.readouterr()
    assert main(["train", "--config", str(tmp_path / "typo.yaml"), "--out", str(tmp_path / "typo")]) == 2
    assert "unknown setting(s) num_env" in capsys.readouterr().err
    assert main(["train", "--config", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "nope")]) == 2
    assert "nope.yaml: no such file" in capsys.readouterr().err
    assert not (tmp_path / "typo").exists() and not (tmp_path / "nope").exists()


# ----------------------------------------------------------------------------- evaluation


def test_bad_checkpoints_and_a_run_folder_as_the_checkpoint(runs, tmp_path, capsys):
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(runs["noveld"]),
                "--scenes",
                TEST_HOUSE,
                "--episodes",
                "1",
                "--episode-steps",
                "8",
                "--quiet",
            ]
        )
        == 0
    )  # fmt: skip  (the run's folder stands for its ckpt.pt)
    capsys.readouterr()
    (tmp_path / "bytes.pt").write_bytes(os.urandom(256))
    (tmp_path / "config.json").write_text("{}")
    torch.save(torch.zeros(3), tmp_path / "tensor.pt")
    torch.save({"policy": {}}, tmp_path / "dict.pt")
    for bad in ("bytes.pt", "config.json", "tensor.pt", "dict.pt"):
        assert main(["eval", "--checkpoint", str(tmp_path / bad), "--scenes", TEST_HOUSE]) == 2
        err = capsys.readouterr().err
        assert f"{tmp_path / bad} is not an eme-nav checkpoint" in err and "ckpt.pt" in err and len(err) < 400, err
    assert main(["eval", "--checkpoint", str(tmp_path / "missing.pt"), "--quiet"]) == 2
    assert "checkpoint not found" in capsys.readouterr().err


def _eval(who: list[str], out: Path, seed: int, capsys) -> dict:
    assert main(["eval", *who, "--scenes", TEST_HOUSE, "--episodes", "2", "--episode-steps", "30", "--seed", str(seed),
                 "--json", "--quiet", "--out", str(out)]) == 0  # fmt: skip
    printed = json.loads(capsys.readouterr().out)
    saved = json.loads((out / "eval.json").read_text())
    assert printed["overall"] == saved["overall"]
    return saved


def test_eval_of_a_checkpoint_and_of_the_reference_agents(runs, tmp_path, capsys):
    for who in (["--checkpoint", str(runs["eme"] / "ckpt.pt")], ["--agent", "random"], ["--agent", "frontier"]):
        out = tmp_path / Path(who[1]).name
        saved = _eval(who, out, 1, capsys)
        assert saved["overall"]["episodes"] == 2 and len(saved["episodes"]) == 2
        assert 0 < saved["overall"]["coverage"]["mean"] <= 1
        assert len(list((out / "maps").glob("*.png"))) == 2
        assert all(sum(e["actions"].values()) == e["steps"] == 30 for e in saved["episodes"])
        mix = saved["overall"]["action_fractions"]
        counts = {a: sum(e["actions"][a] for e in saved["episodes"]) for a in mix}
        assert mix == pytest.approx({a: c / 60 for a, c in counts.items()}, abs=1e-3) and mix["stop"] == 0
        assert saved["episodes"][0]["curve"] != saved["episodes"][1]["curve"]  # two starts, two episodes
    # the seed fixes the starts and the draws: the same seed repeats an evaluation, another changes it
    random = json.loads((tmp_path / "random" / "eval.json").read_text())["episodes"]
    assert _eval(["--agent", "random"], tmp_path / "same", 1, capsys)["episodes"] == random
    assert _eval(["--agent", "random"], tmp_path / "other", 2, capsys)["episodes"] != random


def test_training_with_the_noisy_tv_and_evaluation_choosing_its_own_screen(tmp_path, monkeypatch):
    built: list[ExploreVectorEnv] = []

    class Envs(ExploreVectorEnv):  # the environments train() builds
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            built.append(self)

    monkeypatch.setattr(train_module, "ExploreVectorEnv", Envs)
    run = tmp_path / "run"
    assert main(["train", "--bonus", "none", *TINY_FLAGS, "--feed-forward", "--total-steps", str(ROLLOUT),
                 "--noisy-tv", "--torch-threads", "1", "--quiet", "--out", str(run)]) == 0  # fmt: skip
    assert len(built) == 1 and built[0].core.sim.worlds
    assert all(w.tv_texture is not None for w in built[0].core.sim.worlds)  # every training house has the screen
    assert TrainConfig.from_json(json.loads((run / "config.json").read_text())).env.noisy_tv

    class Screens:  # which worlds of each evaluated scene hold a Noisy-TV screen
        def __init__(self):
            self.seen: list[bool] = []

        def begin(self, scene, env, obs, info):
            self.seen += [w.tv_texture is not None for w in env.core.sim.worlds]

        def step(self, env, actions, obs, info):
            pass

        def end(self, env):
            pass

    agent = PolicyAgent(run / "ckpt.pt")
    for noisy in (False, True):
        screens = Screens()
        settings = EvalSettings(scenes=TEST_HOUSE, episodes=1, episode_steps=8, noisy_tv=noisy)
        result = evaluate(agent, settings, agent.config.env_config(), progress=False, observer=screens)
        assert screens.seen == [noisy] and result.noisy_tv is noisy
        assert (result.overall.screen_in_view is not None) is noisy
        assert all((e.screen_in_view is None) is not noisy for e in result.episodes or [])
    assert result.overall.screen_in_view is not None and 0 <= result.overall.screen_in_view.mean <= 1


def test_training_at_128_pixels_with_the_coverage_reward_and_evaluating_at_that_size(runs, tmp_path, capsys):
    config = tiny("eme", 1, env={"resolution": 128, "reward": "coverage"})
    ckpt = train(config, tmp_path, progress=False, hardware=ONE_THREAD)
    assert float(read_metrics(tmp_path)[0]["extrinsic_reward_mean"]) > 0  # new m² seen: the reward reaches PPO
    assert all(float(r["extrinsic_reward_mean"]) == 0 for r in read_metrics(runs["noveld"]))  # reward-free
    assert PolicyAgent(ckpt).config.env_config().sim.camera.width == 128  # eval renders what the policy saw
    assert main(["eval", "--checkpoint", str(ckpt), "--scenes", TEST_HOUSE, "--episodes", "1", "--episode-steps",
                 "10", "--json", "--quiet"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["overall"]["coverage"]["mean"] > 0


def test_eme_factor_compares_the_trained_houses_with_unseen_ones(runs, tmp_path, capsys):
    run = copy_run(runs["eme"], tmp_path / "run")  # eme-factor writes its result into the run's folder
    assert main(["eme-factor", str(run), "--unseen", TEST_HOUSE, "--envs", "2", "--rollout-steps", "8"]) == 0
    printed = capsys.readouterr().out
    assert "share of factors > 1" in printed and f"unseen ({TEST_HOUSE})" in printed
    result = json.loads((run / "eme_factor.json").read_text())
    assert result["zeta_reference"] > 0 and result["trained"]["zeta_vs_trained"] == pytest.approx(1.0)
    for side in ("trained", "unseen"):
        d = result[side]
        assert d["transitions"] == 16 and 0 <= d["share_above_one"] <= 1 and 1 <= d["q50"] <= d["max"] <= 30
    assert main(["eme-factor", str(runs["noveld"])]) == 2
    assert "trained 'noveld': eme-factor needs a run of eme" in capsys.readouterr().err


def test_probe_bonus_scores_a_trained_runs_bonus_beside_its_initialisation(runs, tmp_path, capsys):
    out = tmp_path / "probe"
    argv = ["probe-bonus", str(runs["eme"]), str(runs["noveld"]), "--init", "eme", "--scenes", TEST_HOUSE,
            "--poses", "6", "--walk-envs", "2", "--turn-angles", "10", "30", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "| forward free |" in printed and "eme at initialisation, 64 px" in printed
    result = json.loads((out / "probe_bonus.json").read_text())
    assert (out / "probe_bonus.png").stat().st_size > 0 and "| forward free |" in (out / "probe_bonus.md").read_text()
    sources = {r["source"] for r in result["results"]}
    # 3 sources x 2 turns; NovelD's episodic count is the probe's own, for 18 envs, not the run's 2
    assert len(result["results"]) == 6 and any(s.startswith("eme @ ") for s in sources)
    assert any(s.startswith("noveld @ ") for s in sources)
    trained = next(r for r in result["results"] if r["source"].startswith("eme @ ") and r["turn_angle"] == 10)
    assert trained["all"]["turn"]["n"] == 12 and "mean_scale" in trained["all"]["turn"]  # EME's terms, each kept
    assert main(argv) == 2 and "--overwrite" in capsys.readouterr().err  # never replaced silently
    assert main(["probe-bonus"]) == 2 and "--init" in capsys.readouterr().err


def test_demo_writes_its_views_plots_maps_and_summary(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--total-steps", "1024", "--episodes", "1", "--out", str(out)]) == 0
    for name in ("first_rgb.png", "first_depth.png", "first_semantic.png", "coverage.png", "training.png",
                 "topdown.png"):  # fmt: skip
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["train_steps"] == 1024 and load_checkpoint(out / "run" / "ckpt.pt")["global_step"] == 1024
    for agent in ("eme", "random"):
        assert 0 < summary[agent]["coverage"]["mean"] <= 1
    assert "coverage on test_000" in capsys.readouterr().out
    # demo and train agree: an existing demo is refused without --resume or --overwrite, at once
    assert main(["demo", "--total-steps", "1024", "--episodes", "1", "--out", str(out)]) == 2
    assert "--resume, or replace it with --overwrite" in capsys.readouterr().err
    assert main(["demo", "--episodes", "0", "--out", str(tmp_path / "other")]) == 2
    assert "--episodes and --total-steps must be >= 1" in capsys.readouterr().err
    assert not (tmp_path / "other").exists()  # refused before any work
    assert main(["demo", "--resume", "--out", str(tmp_path / "fresh")]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_the_bonus_is_split_by_move_turns_and_free_partial_and_blocked_forward_steps():
    """A blocked forward step (which pays a novelty bonus nothing) is kept apart from a free one, by the poses."""
    import math

    from eme_nav.sim.agent import ACTIONS
    from eme_nav.training.train import bonus_by_move, move_kinds

    f, left = ACTIONS["move_forward"], ACTIONS["turn_left"]
    actions = torch.tensor([[f, f, f, left, f]])
    poses = torch.zeros(1, 5, 4)
    next_poses = poses.clone()
    next_poses[0, :, 0] = torch.tensor([0.25, 0.1, 0.0, 0.0, 0.0])  # free, partial (a slide), blocked, a turn
    next_poses[0, 4, :2] = torch.tensor([0.15, 0.2])  # 0.25 m diagonally: free
    kinds = move_kinds(actions, poses, next_poses, step=0.25)
    assert [int(kinds[k].sum()) for k in ("turn", "forward_free", "forward_partial", "forward_blocked")] == [1, 2, 1, 1]
    paid = bonus_by_move(torch.tensor([[2.0, 1.0, 0.0, 0.5, 4.0]]), kinds)
    assert (paid["bonus_turn"], paid["bonus_forward_free"], paid["bonus_forward_partial"]) == (0.5, 3.0, 1.0)
    assert paid["bonus_forward_blocked"] == 0.0 and paid["forward_free_share"] == 0.5
    turning = move_kinds(torch.tensor([[left]]), poses[:, :1], poses[:, :1], 0.25)
    assert math.isnan(bonus_by_move(torch.ones(1, 1), turning)["forward_free_share"])  # no forward attempt
