"""The head-to-head benchmark on a tiny budget: two learned methods and random, 2 seeds x 2 test houses, end to
end; its statistics, resuming, reruns, stored jobs (every bonus on its own: test_bonus_contract.py)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from eme_nav.errors import ConfigError
from eme_nav.jobs.bench_explore import run_benchmark
from eme_nav.jobs.explore_config import ExploreBenchConfig, curve_updates
from eme_nav.options import replace_paths
from eme_nav.rl.config import PPOConfig
from eme_nav.training.config import EnvSettings, PolicySettings, RunSettings, TrainConfig
from eme_nav.training.run_folder import read_metrics

ROOT = Path(__file__).resolve().parents[1]
HOUSES = ("test_001", "test_004")  # the two smallest shipped test houses
METHODS = ("eme", "rnd", "random")
TEMPLATE = TrainConfig(
    env=EnvSettings(scenes="scenes/train/train_000", num_envs=2, resolution=36, episode_steps=16),
    policy=PolicySettings(recurrent=False),
    ppo=PPOConfig(num_steps=16),
    run=RunSettings(total_steps=64),  # 2 updates of 2 envs x 16 steps
)
TINY = ExploreBenchConfig(
    train=TEMPLATE,
    methods=METHODS,
    seeds=2,
    test_scenes="scenes/test/test_001",  # replaced by a folder of both HOUSES in the fixture
    episodes=1,
    eval_points=2,  # a held-out curve point after update 1, the final evaluation at update 2
    sps_rounds=0,
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> ExploreBenchConfig:
    houses = tmp_path_factory.mktemp("houses")
    for house in HOUSES:
        (houses / house).symlink_to(ROOT / "scenes" / "test" / house, target_is_directory=True)
    return replace(TINY, test_scenes=str(houses))


@pytest.fixture(scope="module")
def finished(tmp_path_factory, tiny):
    """The benchmark once; tests that change a benchmark work on a copy (:func:`copy_of`)."""
    out = tmp_path_factory.mktemp("bench")
    return out, _run(tiny, out)


def _run(config: ExploreBenchConfig, out: Path) -> dict:
    """The benchmark's summary as its summary.json holds it (what the returned record writes)."""
    summary = run_benchmark(config, out, progress=False).to_json()
    assert json.loads((out / "summary.json").read_text()) == summary
    return summary


def copy_of(finished, tmp_path) -> Path:
    out = tmp_path / "bench"
    shutil.copytree(finished[0], out)
    return out


def _eval(out: Path, method: str, seed: int, name: str = "clean") -> dict:
    return json.loads((out / "runs" / method / f"seed{seed}" / f"eval_{name}.json").read_text())


def _scores(out: Path, method: str, name: str) -> np.ndarray:
    """(seeds, houses): each seed's coverage on each house, read from its evaluation file."""
    rows = []
    for seed in range(TINY.seeds):
        per_scene = {Path(k).parent.name: v for k, v in _eval(out, method, seed, name)["per_scene"].items()}
        rows.append([per_scene[h]["coverage"]["mean"] for h in HOUSES])
    return np.array(rows)


def test_every_method_trains_and_evaluates_clean_and_noisy(finished):
    out, summary = finished
    assert list(summary["methods"]) == list(METHODS)
    for method, row in summary["methods"].items():
        for name in ("clean", "noisy"):
            for seed in range(TINY.seeds):
                result = _eval(out, method, seed, name)
                assert result["noisy_tv"] is (name == "noisy") and result["overall"]["episodes"] == len(HOUSES)
                assert result["episode_steps"] == TINY.train.env.episode_steps
            mixes = [_eval(out, method, s, name)["overall"]["action_fractions"] for s in range(TINY.seeds)]
            assert row[name]["action_fractions"] == {a: round(np.mean([m[a] for m in mixes]), 4) for a in mixes[0]}
            assert ("screen_in_view" in row[name]) is (name == "noisy")
        if method == "random":
            assert row["kind"] == "agent" and not (out / "runs" / method / "seed0" / "metrics.csv").exists()
            continue
        assert row["kind"] == "learned" and row["coef"] == 1.0
        for seed in range(TINY.seeds):
            metrics = read_metrics(out / "runs" / method / f"seed{seed}")
            assert [int(r["global_step"]) for r in metrics] == [32, 64]
            config = json.loads((out / "runs" / method / f"seed{seed}" / "config.json").read_text())
            assert config["bonus"]["name"] == method and config["run"]["seed"] == seed
            assert config["env"]["num_envs"] == 2 and config["policy"]["recurrent"] is False
        assert row["curve"]["steps"][-1] == 64 and len(row["curve"]["per_seed"]) == TINY.seeds
        size = row["update_size"]  # the fairness check: every method's gradient norms
        assert size["grad_norm_policy"]["mean"] > 0 and size["grad_norm_value"]["mean"] > 0
        assert 0 <= size["grad_clipped"]["mean"] <= 1
    for name in ("summary.json", "training_coverage.png", "heldout_clean.png", "heldout_noisy.png", "heldout_iqm.png",
                 "prob_improvement_clean.png", "prob_improvement_noisy.png", "heldout_curve.png"):  # fmt: skip
        assert (out / name).stat().st_size > 1000, name
    table = (out / "summary.md").read_text()
    rows = [line.split(" | ")[0][2:] for line in table.splitlines() if line.startswith("| ") and " ± " in line]
    assert rows == ["method", *METHODS, "method", *METHODS, "eme", "rnd"]  # test split clean, Noisy-TV, update sizes
    assert "score matrix of 2 seeds x 2 test houses" in table and "2,000 stratified-bootstrap replicates" in table


def test_the_summary_scores_each_method_on_its_seeds_by_houses_matrix(finished):
    out, summary = finished
    assert summary["houses"] == list(HOUSES) and summary["statistics"]["replicates"] == 2000
    for method, row in summary["methods"].items():
        for name in ("clean", "noisy"):
            r, scores = row[name], _scores(out, method, name)
            np.testing.assert_allclose(r["scores"], scores)
            overall = [_eval(out, method, s, name)["overall"]["coverage"]["mean"] for s in range(TINY.seeds)]
            assert r["per_seed"] == overall
            assert r["coverage"] == pytest.approx({"mean": np.mean(overall), "std": np.std(overall)}, abs=1e-4)
            middle = np.sort(scores.ravel())[1:3]  # IQM of 4 scores: the mean of the middle two
            assert r["iqm"]["value"] == pytest.approx(middle.mean(), abs=1e-4)
            low, high = r["iqm"]["ci"]
            assert low < high and low <= r["iqm"]["value"] <= high and low >= scores.min() - 1e-4
            assert r["mean_ci"][0] < r["mean_ci"][1]
            assert set(r["prob_improvement"]) == {"random", "eme"} - {method}
            for baseline, p in r["prob_improvement"].items():
                other = _scores(out, baseline, name)
                # P(X > Y) per house over the 2 x 2 seed pairs, ties a half, averaged over houses
                wins = (scores[:, None, :] > other[None, :, :]) + 0.5 * (scores[:, None, :] == other[None, :, :])
                assert p["p"] == pytest.approx(wins.mean(), abs=1e-4), (method, baseline, name)
                assert p["ci"][0] <= p["p"] <= p["ci"][1]
    for name in ("clean", "noisy"):  # each way round: P(X > Y) + P(Y > X) = 1
        eme, random = (summary["methods"][m][name]["prob_improvement"] for m in ("eme", "random"))
        assert eme["random"]["p"] + random["eme"]["p"] == pytest.approx(1, abs=2e-4)


def test_the_held_out_curve_evaluates_the_kept_checkpoints(finished):
    out, summary = finished
    for method, row in summary["methods"].items():
        curve = row["heldout_curve"]
        if method == "random":  # a reference agent does not learn: its final evaluation, drawn flat
            assert curve == {"flat": True, "iqm": row["clean"]["iqm"]["value"], "ci": row["clean"]["iqm"]["ci"]}
            continue
        assert curve["updates"] == [1, 2] and curve["steps"] == [32, 64] and curve["episodes_per_scene"] == [1, 1]
        assert curve["iqm"][-1] == row["clean"]["iqm"]["value"]  # the last point is the final evaluation
        for seed in range(TINY.seeds):
            run = out / "runs" / method / f"seed{seed}"
            assert (run / "ckpt_u00001.pt").is_file() and (run / "ckpt_u00002.pt").is_file()
            point = json.loads((run / "curve" / "u00001.json").read_text())
            assert (point["update"], point["global_step"], point["episodes_per_scene"]) == (1, 32, 1)
            assert sorted(Path(k).parent.name for k in point["per_scene"]) == list(HOUSES)
            last = json.loads((run / "curve" / "u00002.json").read_text())
            assert last["overall"] == _eval(out, method, seed)["overall"]  # copied, not evaluated again
    assert "| 32 steps | 64 steps |" in (out / "summary.md").read_text()


def test_jobs_on_worker_processes_give_what_they_give_in_one(finished, tiny, tmp_path):
    """The documented benchmarks run a job per process (--workers 2): the same seeds, the same results."""
    out, summary = finished
    parallel = _run(replace(tiny, methods=("random",), workers=2), tmp_path)
    for name in ("clean", "noisy"):
        assert parallel["methods"]["random"][name] == summary["methods"]["random"][name] | {
            "prob_improvement": {}  # no EME in this benchmark to compare with
        }  # fmt: skip
    for seed in range(TINY.seeds):
        assert _eval(tmp_path, "random", seed)["per_scene"] == _eval(out, "random", seed)["per_scene"]


def test_a_rerun_only_runs_missing_jobs_and_refuses_other_settings(finished, tiny, tmp_path):
    out = copy_of(finished, tmp_path)
    before = _mtimes(out / "runs")
    cut = out / "runs" / "rnd" / "seed1" / "eval_noisy.json"
    cut.unlink()  # a job cut off before its last evaluation
    summary = _run(replace(tiny, seeds=3, methods=("random", "rnd")), out)
    after = _mtimes(out / "runs")
    # finished jobs are not redone: only the missing evaluation (and evaluate's copy beside its maps) is written
    assert {p for p in before if after[p] != before[p]} == {cut, cut.with_suffix("") / "eval.json"}
    assert {p.relative_to(out / "runs").parts[:2] for p in set(after) - set(before)} == {
        ("random", "seed2"), ("rnd", "seed2")  # the new seed
    }  # fmt: skip
    assert list(summary["methods"]) == ["random", "rnd"]  # the methods may change between sessions
    assert len(summary["methods"]["random"]["clean"]["per_seed"]) == 3
    for setting in ({"train.run.total_steps": 128}, {"train.policy.recurrent": True}, {"train.env.episode_steps": 8}):
        with pytest.raises(ConfigError, match=f"different {next(iter(setting))}"):
            run_benchmark(replace_paths(tiny, setting), out, progress=False)


def test_extra_scenes_and_a_lost_curve_point_are_evaluated_alone(finished, tiny, tmp_path):
    out = copy_of(finished, tmp_path)
    before = _mtimes(out / "runs")  # extra scenes added later: only their evaluations run
    more = replace(tiny, extra_test_scenes=("scenes/train/train_000",))
    summary = _run(more, out)
    after = _mtimes(out / "runs")
    extras = {
        *out.glob("runs/*/seed*/extra/train_000.json"),  # the result, and evaluate's copy beside its maps
        *out.glob("runs/*/seed*/extra/train_000/eval.json"),
    }
    assert len(extras) == 2 * len(METHODS) * TINY.seeds
    assert {p for p in after if after[p] != before.get(p)} == extras
    extra = summary["methods"]["eme"]["extra_test_scenes"]["train_000"]
    assert extra["houses"] == ["train_000"] and len(extra["scores"]) == TINY.seeds
    assert extra["iqm"]["ci"][0] <= extra["iqm"]["value"] <= extra["iqm"]["ci"][1]
    assert summary["houses"] == list(HOUSES)  # reported apart from the test split
    assert "Extra unseen scenes" in (out / "summary.md").read_text()

    run_benchmark(more, out, progress=False)  # nothing left to do
    assert _mtimes(out / "runs") == after
    lost = out / "runs" / "rnd" / "seed1" / "curve" / "u00001.json"
    lost.unlink()  # one lost curve point: only it is evaluated again
    run_benchmark(more, out, progress=False)
    again = _mtimes(out / "runs")
    assert {p for p in again if again[p] != after.get(p)} == {lost}

    with pytest.raises(ConfigError, match="different eval_points"):
        run_benchmark(replace(more, eval_points=3), out, progress=False)
    # a benchmark written before the training template, and before the policy, curve and extra-scene settings
    # existed: feed-forward runs without kept checkpoints
    flat = _flat_benchmark_json(more)
    t = more.train
    (out / "benchmark.json").write_text(json.dumps(flat))
    with pytest.raises(ConfigError, match="different eval_points"):  # recurrent=False matches the old default
        run_benchmark(more, out, progress=False)
    with pytest.raises(ConfigError, match="different train.policy.recurrent, eval_points"):
        run_benchmark(replace_paths(more, {"train.policy.recurrent": True}), out, progress=False)
    migrated = ExploreBenchConfig.from_json(flat)  # what it ran, exactly: PPO's minibatches as the old rule made them
    assert migrated.train.ppo.num_minibatches == min(16, t.env.num_envs * t.ppo.num_steps // 2)
    assert migrated.train.policy.recurrent is False and migrated.eval_points == 0


def _flat_benchmark_json(config: ExploreBenchConfig) -> dict:
    """The flat benchmark.json the benchmark wrote before its training template, before the policy, curve,
    extra-scene and Noisy-TV-training settings existed."""
    t = config.train
    return {"methods": list(config.methods), "seeds": config.seeds, "steps": t.run.total_steps,
            "envs": t.env.num_envs, "resolution": t.env.resolution, "train_scenes": t.env.scenes,
            "test_scenes": config.test_scenes, "data_root": None, "episodes": config.episodes,
            "episode_steps": t.env.episode_steps, "lr": None, "entropy_coef": None, "rollout_steps": t.ppo.num_steps,
            "reward": "none", "bonus_coef": None, "normalize_bonus": True, "bonus_options": {}, "sps_rounds": 0,
            "sps_updates": 2, "workers": 1, "extra": {}}  # fmt: skip


def _mtimes(root) -> dict:
    return {p: p.stat().st_mtime_ns for p in root.rglob("*.json")}


def test_a_half_trained_run_resumes_from_its_checkpoint_and_speeds_are_measured(finished, tiny, tmp_path):
    out = copy_of(finished, tmp_path)
    run = out / "runs" / "eme" / "seed0"
    for name in ("train.json", "eval_clean.json", "eval_noisy.json"):  # as if killed after training
        (run / name).unlink()
    summary = _run(replace(tiny, methods=("eme", "random"), sps_rounds=1, sps_updates=1), out)
    rows = (run / "metrics.csv").read_text().strip().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]  # resumed at the end: no update repeated
    assert json.loads((run / "train.json").read_text())["global_step"] == 64
    sps = json.loads((out / "sps.json").read_text())["sps"]  # side by side against plain PPO, in one process
    assert set(sps) == {"env_only", "none", "eme"}
    row = summary["methods"]["eme"]
    assert row["sps"] == sps["eme"] and summary["ppo_sps"] == sps["none"] and summary["env_only_sps"] == sps["env_only"]
    assert row["cost_vs_ppo"] == round(sps["none"] / sps["eme"], 3)
    assert "cost vs PPO" in (out / "summary.md").read_text() and "plain PPO" in (out / "summary.md").read_text()


def test_run_diagnostics_read_the_columns_training_logs(finished):
    from eme_nav.jobs.diagnostics import diagnose

    out, _ = finished
    result = diagnose(out)
    assert set(result) == {"eme", "rnd"} and result["eme"]["runs"] == 2  # reference agents do not train
    for quantity in ("approx KL", "clip fraction", "value / policy gradient", "turn / forward bonus"):
        assert quantity in result["eme"] and quantity in result["rnd"], quantity
    assert "factor > 1" in result["eme"] and "factor > 1" not in result["rnd"]
    # 2 updates: the first third is update 1, the middle third update 2, the last third none
    for quantity, column in (("approx KL", "approx_kl"), ("factor > 1", "bonus_scale_above_one")):
        first = [float(read_metrics(out / "runs" / "eme" / f"seed{s}")[0][column]) for s in range(TINY.seeds)]
        middle = [float(read_metrics(out / "runs" / "eme" / f"seed{s}")[1][column]) for s in range(TINY.seeds)]
        stats = result["eme"][quantity]
        assert stats["first"]["mean"] == pytest.approx(np.mean(first), abs=1e-4)
        assert stats["middle"]["mean"] == pytest.approx(np.mean(middle), abs=1e-4)
        assert stats["last"] == {"mean": None, "std": None}


def test_ablation_rows_read_a_benchmark_folder_as_the_reference(finished):
    from eme_nav.jobs import ablation

    out, summary = finished
    itself, against = ablation.compare(out, [("row", out, "eme,rnd:eme")])
    assert itself["finished"] and itself["p_as_benchmarked_better"]["p"] == 0.5  # a method against itself: all ties
    assert itself["ablated_iqm"]["value"] == itself["as_benchmarked_iqm"]["value"]
    assert itself["ablated_iqm"]["value"] == summary["methods"]["eme"]["clean"]["iqm"]["value"]
    assert (against["ablated"], against["as_benchmarked"]) == ("rnd", "eme")
    p_rnd = summary["methods"]["rnd"]["clean"]["prob_improvement"]["eme"]["p"]  # P(rnd > eme)
    assert against["p_as_benchmarked_better"]["p"] == pytest.approx(1 - p_rnd, abs=1e-4)
    (noisy,) = ablation.compare(out, [("row", out, "eme")], evaluation="noisy")
    assert noisy["ablated_iqm"]["value"] == summary["methods"]["eme"]["noisy"]["iqm"]["value"]


def test_stored_jobs_restore_into_a_benchmark_that_skips_them(finished, tiny, tmp_path):
    from eme_nav.jobs import job_store

    out, summary = finished
    runs = tmp_path / "runs"
    shutil.copytree(out, runs / "bench", ignore=shutil.ignore_patterns("summary.*", "*.png", "*.pt"))
    unfinished = runs / "bench" / "runs" / "rnd" / "seed1" / "eval_noisy.json"
    unfinished.unlink()  # a job cut off before its last evaluation is not stored: it reruns
    store = tmp_path / "store"
    assert job_store.save(runs, store) == len(METHODS) * TINY.seeds - 1
    assert not (store / "bench" / "runs" / "rnd" / "seed1").exists()
    fresh = tmp_path / "fresh"
    assert job_store.restore(store, fresh) > 0 and job_store.restore(store, fresh) == 0  # never overwrites
    kept = {p: p.stat().st_mtime_ns for p in (fresh / "bench" / "runs").rglob("*.json")}
    again = _run(tiny, fresh / "bench")
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # restored jobs are not redone
    assert (fresh / "bench" / "runs" / "rnd" / "seed1" / "eval_noisy.json").exists()  # the unfinished one is
    for method in ("eme", "random"):  # jobs restored from the store score as they did
        for name in ("clean", "noisy"):
            assert again["methods"][method][name]["scores"] == summary["methods"][method][name]["scores"]


def test_curve_points_are_evenly_spaced_and_end_at_the_last_update():
    assert curve_updates(50, 4) == (13, 25, 38, 50)
    assert curve_updates(2, 4) == (1, 2) and curve_updates(1, 4) == (1,) and curve_updates(50, 0) == ()
    assert TINY.train_config("eme", 0).run.keep_checkpoints == (1, 2)
    assert replace(TINY, eval_points=1).train_config("eme", 0).run.keep_checkpoints == (2,)
    assert ExploreBenchConfig().train_config("eme", 0).policy.recurrent  # the paper's GRU by default
    assert TINY.train_config("eme", 0).policy.recurrent is False


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match="unknown method"):
        replace(TINY, methods=("eme", "nope"))
    with pytest.raises(ConfigError, match="each method once"):
        replace(TINY, methods=("eme", "eme"))
    with pytest.raises(ConfigError, match="must be >= 1, got 0"):
        replace_paths(TINY, {"train.env.num_envs": 0})
    with pytest.raises(ConfigError, match="less than one rollout"):
        replace_paths(TINY, {"train.run.total_steps": 16})


def test_cli_names_a_bad_method_without_a_traceback(tmp_path, capsys):
    from eme_nav.cli import main

    assert main(["bench", "explore", "--methods", "eme,nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("eme-nav: error: unknown method(s) nope: choose from ") and "Traceback" not in err


def test_the_cli_flags_reach_the_benchmark(tmp_path, monkeypatch):
    from eme_nav import cli
    from eme_nav.jobs import bench_explore

    seen = {}

    def record(config, out, **_):
        seen["config"] = config
        (Path(out) / "summary.md").write_text("")

    monkeypatch.setattr(bench_explore, "run_benchmark", record)
    argv = ["bench", "explore", "--methods", "rnd,random", "--raw-bonus", "--bonus-coef", "0.1", "--feed-forward"]
    argv += ["--steps", "2048", "--envs", "4", "--rollout-steps", "32", "--lr", "1e-4", "--entropy-coef", "0.01"]
    argv += ["--reward", "coverage", "--train-noisy-tv", "--eval-points", "2", "--episode-steps", "50"]
    assert cli.main([*argv, "--out", str(tmp_path)]) == 0
    config = seen["config"]
    assert config.methods == ("rnd", "random") and not config.train.bonus.normalize and config.train.bonus.coef == 0.1
    trained = config.train_config("rnd", 3)
    assert (trained.bonus.name, trained.bonus.normalize, trained.coef) == ("rnd", False, 0.1)
    assert not trained.policy.recurrent and trained.env.reward == "coverage" and trained.env.noisy_tv
    assert (trained.run.total_steps, trained.run.seed, trained.env.num_envs, trained.ppo.num_steps) == (2048, 3, 4, 32)
    assert (trained.ppo.lr, trained.ppo.entropy_coef) == (1e-4, 0.01)
    assert trained.env.episode_steps == 50 and trained.run.keep_checkpoints == (8, 16)
    assert cli.main(["bench", "explore", "--methods", "rnd,random", "--out", str(tmp_path)]) == 0
    paper = seen["config"]  # the defaults are the paper runs' settings: 5 seeds, GRU, curves
    assert paper.train.bonus.normalize and paper.train.policy.recurrent and paper.seeds == 5 and paper.eval_points == 4
    # EME, its two ablations and the six baselines, then the reference agents (the episodic-term ablations and
    # plain PPO are run by name)
    learned = {"eme", "eme-static", "eme-ep", "icm", "rnd", "ride", "noveld", "e3b", "liberty"}
    assert set(ExploreBenchConfig().methods) == learned | {"random", "frontier"}
    assert paper.train_config("rnd", 0).ppo == replace(trained.ppo, lr=7e-5, entropy_coef=5e-5, num_steps=128)


def test_training_with_the_noisy_tv_is_a_setting_of_the_benchmark(tiny, tmp_path):
    config = replace_paths(tiny, {"methods": ("none", "random"), "seeds": 1, "train.run.total_steps": 32,
                                  "eval_points": 0, "train.env.noisy_tv": True})  # fmt: skip
    summary = _run(config, tmp_path)
    trained = json.loads((tmp_path / "runs" / "none" / "seed0" / "config.json").read_text())
    assert trained["env"]["noisy_tv"] is True and summary["config"]["train"]["env"]["noisy_tv"] is True
    assert _eval(tmp_path, "none", 0)["noisy_tv"] is False  # evaluation sets the screen itself
    assert "with the Noisy-TV screen on" in (tmp_path / "summary.md").read_text()
    for row in summary["methods"].values():  # how much of the time the screen was in sight
        assert 0 <= row["noisy"]["screen_in_view"]["mean"] <= 1 and "screen_in_view" not in row["clean"]
    with pytest.raises(ConfigError, match="different train.env.noisy_tv"):
        run_benchmark(replace_paths(config, {"train.env.noisy_tv": False}), tmp_path, progress=False)
    # a benchmark written before the setting existed trained without the screen
    flat = {**_flat_benchmark_json(config), "recurrent": False, "eval_points": 0}
    (tmp_path / "benchmark.json").write_text(json.dumps(flat))
    with pytest.raises(ConfigError, match="different train.env.noisy_tv"):
        run_benchmark(config, tmp_path, progress=False)


def test_cli_names_a_bad_curve_setting(tmp_path, capsys):
    from eme_nav.cli import main

    assert main(["bench", "explore", "--eval-points", "-1", "--out", str(tmp_path)]) == 2
    assert "--eval-points must be >= 0" in capsys.readouterr().err
    same = ["scenes/test/test_000", "scenes/val/test_000"]
    assert main(["bench", "explore", "--extra-test-scenes", *same, "--out", str(tmp_path)]) == 2
    assert "--extra-test-scenes must name scenes with different folder names" in capsys.readouterr().err


def test_ablation_settings_reach_the_training_runs():
    """--bonus-option and --bonus-coef are how the docs' ablation rows are run."""

    def bench(methods, **bonus) -> ExploreBenchConfig:
        return replace_paths(
            ExploreBenchConfig(), {"methods": methods, **{f"train.bonus.{k}": v for k, v in bonus.items()}}
        )

    config = bench(("eme", "eme-ep", "random"), options={"updates": 4, "replay": 1024})
    assert config.train_config("eme", 0).bonus.options == {"updates": 4, "replay": 1024}
    assert config.train_config("eme-ep", 0).bonus.options == {"updates": 4, "replay": 1024}
    assert config.train_config("none", 0).bonus.options == {}  # what the reference agents' env config comes from
    with pytest.raises(ConfigError, match="--bonus-option updates"):  # every learned method gets the options
        bench(("eme", "rnd"), options={"updates": 4})
    with pytest.raises(ConfigError, match="steps"):
        bench(("eme",), options={"steps": 4})
    noveld = bench(("noveld", "random"), name="noveld", options={"rnd.lr": 3e-4})  # any bonus's own settings
    assert noveld.train_config("noveld", 0).bonus.options == {"rnd.lr": 3e-4}
    coef = bench(("rnd", "random"), coef=0.1)
    assert coef.train_config("rnd", 0).coef == 0.1 and coef.train_config("none", 0).coef == 0.0
    assert bench(("rnd",)).train_config("rnd", 0).coef == 1.0
    assert bench(("rnd",), normalize=False).train_config("rnd", 0).bonus.normalize is False
    assert bench(("rnd",)).train_config("rnd", 0).bonus.normalize


def test_a_goal_task_benchmark_scores_success_and_spl_over_ppo_alone(tiny, tmp_path):
    """--task pointgoal: every method trains with the task's reward and is evaluated on the first episodes of the
    shipped test set; success and SPL get the IQM and P(improvement) coverage gets, PPO alone among the baselines."""
    goal = {"methods": ("none", "eme", "random", "shortest-path"), "seeds": 1, "eval_points": 1,
            "train.env.task": "pointgoal", "train.env.reward": "dense", "train.env.episode_steps": 300}  # fmt: skip
    with pytest.raises(ConfigError, match="no shipped pointgoal episode set for --test-scenes"):
        run_benchmark(replace_paths(tiny, goal), tmp_path, progress=False)  # a folder of houses needs a file
    with pytest.raises(ConfigError, match="--test-episodes nope.json.gz: no such episode file"):
        run_benchmark(replace_paths(tiny, {**goal, "test_episodes": "nope.json.gz"}), tmp_path, progress=False)
    assert not list(tmp_path.iterdir())  # refused before anything is written
    config = replace_paths(tiny, {**goal, "test_episodes": "pointnav:test"})  # it names the folder's houses too
    summary = _run(config, tmp_path)
    evaluated = _eval(tmp_path, "none", 0)
    assert evaluated["task"] == "pointgoal" and evaluated["overall"]["episodes"] == len(HOUSES)  # the first per house
    assert "episode_success" in read_metrics(tmp_path / "runs" / "eme" / "seed0")[0]
    rows = summary["methods"]
    for m, row in rows.items():
        nav = row["clean"]["navigation"]
        assert set(nav) == {"success", "spl"} and np.array(nav["spl"]["scores"]).shape == (1, len(HOUSES))
        assert set(nav["spl"].get("prob_improvement", {})) == {"none", "random", "eme"} - {m}
    oracle = rows["shortest-path"]["clean"]["navigation"]
    assert oracle["success"]["iqm"]["value"] == 1.0 and oracle["spl"]["iqm"]["value"] > 0.8  # the metric's check
    assert oracle["spl"]["prob_improvement"]["random"]["p"] >= 0.5
    assert rows["eme"]["heldout_curve"]["score"] == "success"
    page = (tmp_path / "summary.md").read_text()
    assert "| method | success IQM [95% CI] | SPL IQM [95% CI]" in page and "`pointnav:test`" in page
    assert (tmp_path / "task_iqm.png").exists()


def test_the_cli_gives_a_goal_task_its_reference_agents(tmp_path, monkeypatch):
    from eme_nav import cli
    from eme_nav.jobs import bench_explore

    seen = {}

    def record(config, out, **_):
        seen["config"] = config
        (Path(out) / "summary.md").write_text("")

    monkeypatch.setattr(bench_explore, "run_benchmark", record)
    assert cli.main(["bench", "explore", "--task", "pointgoal", "--reward", "sparse", "--out", str(tmp_path)]) == 0
    config = seen["config"]
    assert config.methods[-2:] == ("random", "shortest-path") and "frontier" not in config.methods
    assert config.train_config("eme", 0).env.reward == "sparse" and config.eval_settings(0).task == "pointgoal"
    assert config.eval_settings(0).first_episodes == config.episodes
    assert cli.main(["bench", "explore", "--test-episodes", "pointnav:test", "--out", str(tmp_path)]) == 2
