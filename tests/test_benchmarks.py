"""The benchmark commands run end to end on tiny budgets and report what docs/benchmarks.md quotes
(never timed here: the machine is shared, so only the figures' presence, structure and wiring are checked)."""

from __future__ import annotations

import json

import pytest

from eme_nav.jobs.bench_learner import bench_learner
from eme_nav.jobs.bench_train import PHASES, bench_train
from eme_nav.rl.hardware import Hardware
from eme_nav.training.config import EnvSettings, TrainConfig


def _table_rows(table: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in table.splitlines() if line.startswith("| ")]


@pytest.fixture(scope="module")
def trained():
    return bench_train(
        TrainConfig(env=EnvSettings(scenes="scenes/train/train_000", num_envs=2, resolution=36)),
        updates=1,
        rounds=1,
        bonuses=("none", "eme"),
        hardware=Hardware(device="cpu"),
        thread_policies=((1, 1), (1, None)),
        background_load=1,
        peak_seconds=0.3,
    )


def test_bench_train_reports_every_phase_of_every_variant(trained):
    r = trained
    assert (r["envs"], r["resolution"], r["background_load"], r["rounds"], r["updates_per_round"]) == (2, 36, 1, 1, 1)
    assert [v["name"] for v in r["variants"]] == [
        "none@fp32,r1/u1",
        "eme@fp32,r1/u1",
        "none@fp32,r1/uauto",
        "eme@fp32,r1/uauto",
    ]
    assert r["sps"] == {"env_only": r["env_only"]["sps"], **{v["name"]: v["sps"] for v in r["variants"]}}
    for v in r["variants"]:
        phases = v["seconds_per_update"]
        assert set(phases) == set(PHASES.values())
        assert phases["rollout_env"] > 0 and phases["rollout_policy"] > 0 and phases["ppo_update"] > 0
        assert (phases["bonus_update"] > 0) is (v["bonus"] == "eme"), v  # plain PPO learns no bonus
        assert v["seconds_per_update_total"] >= sum(phases.values()) - 5e-3  # the update's wall time, in turn
        assert 0 < v["learner_share"] < 1 and v["ppo_update_gflop_per_s"] > 0
        h = v["hardware"]
        assert h["device"] == "cpu" and h["precision"] == "fp32" and h["rollout_threads"] == 1
    fixed, auto = r["variants"][0], r["variants"][2]
    assert fixed["learner_threads_used"] == 1 and fixed["hardware"]["torch_threads"] == 1  # the policy was applied
    assert auto["hardware"]["torch_threads"] == "auto" and auto["learner_threads_used"] >= 1
    v = r["variants"]
    assert v[0]["cost_vs_ppo"] == v[2]["cost_vs_ppo"] == 1.0  # PPO against itself
    for eme, ppo in ((v[1], v[0]), (v[3], v[2])):  # each bonus against PPO under its own thread policy
        assert eme["cost_vs_ppo"] == round(eme["seconds_per_update_total"] / ppo["seconds_per_update_total"], 3)
    assert r["ppo_update_gflop"] > 0 and r["fp32_peak_gflop_per_s"] > 0
    peak = r["fp32_peak_gflop_per_s"]
    for row in v:  # the update against the peak measured in the same run (both rounded), and how busy the cores were
        assert row["ppo_update_x_peak"] == pytest.approx(row["ppo_update_gflop_per_s"] / peak, abs=5e-4 + 0.05 / peak)
        assert all(0 < row[k] <= 1.05 for k in ("cores_busy", "cores_busy_rollout", "cores_busy_learn")), row
    assert fixed["cores_busy_learn"] < 0.75  # one learner thread of two cores


def test_bench_train_measures_overlap_beside_the_updates_in_turn():
    r = bench_train(
        TrainConfig(env=EnvSettings(scenes="scenes/train/train_000", num_envs=2, resolution=36)),
        updates=1,
        rounds=1,
        bonuses=("none",),
        hardware=Hardware(device="cpu"),
        with_overlap=True,
        peak_seconds=0.3,
    )
    turn, beside = r["variants"]
    assert (turn["name"], beside["name"], beside["overlap"]) == ("none", "none+overlap", True)
    assert beside["cost_vs_ppo"] == 1.0  # against PPO with the same overlap
    # beside the update the rollout's seconds were spent during the last update: the wall time is less than the sum
    assert beside["seconds_per_update_total"] < sum(beside["seconds_per_update"].values())
    assert beside["cores_busy_rollout"] != beside["cores_busy_rollout"] and 0 < beside["cores_busy"] <= 1.05  # NaN
    assert "| PPO, overlap |" in r["table"] and "| — / — /" in r["table"]


def test_bench_train_measures_a_goal_task_step_beside_an_explore_step():
    r = bench_train(
        TrainConfig(env=EnvSettings(scenes="scenes/train/train_000", num_envs=2, resolution=36)),
        updates=1,
        rounds=1,
        bonuses=("none",),
        hardware=Hardware(device="cpu"),
        tasks=("pointgoal",),
        peak_seconds=0.3,
    )
    explore, task = r["variants"]
    assert (explore["name"], task["name"], task["task"]) == ("none", "none@pointgoal", "pointgoal")
    assert task["cost_vs_ppo"] == 1.0 and "cost_vs_explore" not in explore
    assert task["cost_vs_explore"] == round(task["seconds_per_update_total"] / explore["seconds_per_update_total"], 3)
    assert "| PPO on pointgoal |" in r["table"] and f"{task['cost_vs_explore']:.2f}x PPO exploring" in r["table"]
    with pytest.raises(ValueError, match="keep none in the bonuses"):
        bench_train(TrainConfig(), bonuses=("eme",), tasks=("pointgoal",))


def test_bench_train_table_shows_the_numbers_it_returns(trained):
    r = trained
    rows = _table_rows(r["table"])
    assert rows[0][0] == "variant" and rows[1][0] == "env only (random actions)"
    assert rows[1][3] == f"{r['env_only']['sps']:.0f}"
    for row, v in zip(rows[2:], r["variants"]):
        label = "PPO" if v["bonus"] == "none" else f"PPO + {v['bonus']}"
        threads = f"{v['hardware']['rollout_threads']}/{v['hardware']['torch_threads']} ({v['learner_threads_used']:g})"
        assert row[:4] == [label, "fp32", threads, f"{v['sps']:.0f}"]
        assert row[10] == f"{v['seconds_per_update']['bonus_update']:.3f}"
        assert row[11] == f"{v['ppo_update_gflop_per_s']:.1f} ({v['ppo_update_x_peak']:.2f}x)"
        assert row[13] == f"{v['cores_busy_rollout']:.0%} / {v['cores_busy_learn']:.0%} / {v['cores_busy']:.0%}"
    assert len(rows) == 2 + len(r["variants"])
    assert "1 busy process beside it" in r["table"] and "(seconds per 256-step update;" in r["table"]


def test_bench_learner_measures_each_choice_against_its_alternatives():
    r = bench_learner(resolution=36, rollout=256, seconds=0.05, hardware=Hardware(device="cpu"))
    groups = r["groups"]
    assert len(groups) == 7
    first = next(iter(groups.values()))["variants"]
    assert list(first) == ["fp32 NCHW", "fp32 channels-last", "bf16 channels-last"]
    assert all(v["gflop_per_s"] > 0 for v in first.values())
    rows = _table_rows(r["table"])[1:]
    assert [row[1] for row in rows] == [name for g in groups.values() for name in g["variants"]]
    for row, (title, variant) in zip(rows, [(t, v) for t, g in groups.items() for v in g["variants"].values()]):
        assert row[0] in ("", title) and float(row[3]) == pytest.approx(variant["ms"], abs=0.006)
    assert [row[0] for row in rows if row[0]] == list(groups)  # each group's title once, on its first row
    assert "grouped convolutions (shipped)" in groups[next(t for t in groups if t.startswith("EME reward"))]["variants"]
    assert "torch.vmap over 6 models" in r["table"] and "SimpleCNN + GRU 512" in r["table"]


def test_bench_render_measures_every_mode_of_each_size(capsys):
    """Through the command line, as docs/benchmarks.md runs it."""
    from eme_nav.cli import main
    from eme_nav.jobs.bench_render import MODES

    argv = ["bench", "render", "scenes/train/train_000", "--envs", "2", "--sizes", "16", "24", "--seconds", "0.05"]
    assert main([*argv, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["scene"].endswith("train_000.glb") and r["envs"] == 2 and r["triangles"] > 1000
    assert [row["size"] for row in r["rows"]] == [16, 24]
    for row in r["rows"]:
        assert set(row["fps"]) == set(MODES) and all(v > 0 for v in row["fps"].values())
        assert (
            row["rgbd_semantic_vs_raw"] > 0 and row["env_step_vs_rgbd_semantic"] > 0 and row["pointgoal_step_cost"] > 0
        )
    assert r["world_mb"] > 0  # one world's resident memory, measured in a fresh process
    rows = _table_rows(r["table"])
    assert [row[0] for row in rows[1:]] == ["16", "24"] and rows[1][5] == f"{r['rows'][0]['fps']['env_step']:.0f}"


def test_bench_distributed_runs_one_process_and_two_ranks_side_by_side():
    from eme_nav.cli import build_parser
    from eme_nav.jobs.bench_distributed import bench_distributed
    from eme_nav.jobs.distributed_config import DistributedBenchConfig
    from eme_nav.options import build_config

    argv = "bench distributed --ranks 1 2 --envs 2 --threads 2 --bonuses none --updates 1 --rounds 1 --resolution 36"
    argv += " --scenes scenes/train/train_000 --rollout-steps 16 --sync-fracs 0.5"
    args = build_parser().parse_args(argv.split())
    config = build_config(DistributedBenchConfig(), args, args.config_flags)  # the flags generated from the config
    assert config.train.env.num_envs == 2 and config.train.ppo.num_steps == 16 and config.sync_fracs == (0.5,)
    assert config.train.policy.recurrent is False  # the template's policy, as the documented numbers were taken
    result = bench_distributed(config, progress=False)
    rows = {(r["ranks"], r["sync_frac"]): r for r in result["rows"]}
    assert sorted(rows) == [(1, 0.0), (2, 0.5)]  # preemption only where there are ranks to preempt
    assert rows[1, 0.0]["vs_one_process"] == 1.0 and rows[1, 0.0]["allreduce_s"] == 0.0  # one process reduces nothing
    assert rows[2, 0.5]["envs_per_rank"] == 1 and rows[2, 0.5]["threads_per_rank"] == 1
    assert rows[2, 0.5]["allreduce_s"] > 0 and 0 < rows[2, 0.5]["allreduce_share_of_update"] < 1
    # 1 env x 16 steps per rank splits into PPO's 16 minibatches only whole: the floor forbids any cut
    assert rows[1, 0.0]["steps_per_update"] == rows[2, 0.5]["steps_per_update"] == 32
    assert all(r["steps_per_s"] > 0 for r in rows.values()) and "2 x 1 (1) | 0.5 |" in result["table"]


def test_bench_distributed_refuses_shares_that_do_not_divide():
    from eme_nav.errors import ConfigError
    from eme_nav.jobs.distributed_config import DistributedBenchConfig
    from eme_nav.training.config import EnvSettings, TrainConfig

    with pytest.raises(ConfigError, match="--envs 3 and --threads 2 must divide evenly"):
        DistributedBenchConfig(TrainConfig(env=EnvSettings(num_envs=3)), ranks=(1, 2))
