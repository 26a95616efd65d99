"""The head-to-head benchmark on a tiny budget: every method end to end, outputs, resuming."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from eme_nav.agents import AGENTS
from eme_nav.jobs.bench_explore import ExploreBenchConfig, run_benchmark
from eme_nav.bonus.registry import BONUSES
from eme_nav.errors import ConfigError

TINY = ExploreBenchConfig(methods=(*BONUSES, *AGENTS), seeds=1, steps=32, envs=2, rollout_steps=16,
                          train_scenes="scenes/train/train_000", test_scenes="scenes/test/test_000",
                          episodes=1, episode_steps=16, sps_rounds=0)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    return out, run_benchmark(TINY, out, progress=False)


def test_every_method_trains_and_evaluates_clean_and_noisy(bench):
    out, summary = bench
    assert list(summary["methods"]) == list(TINY.methods)
    for method, row in summary["methods"].items():
        for name in ("clean", "noisy"):
            assert 0 < row[name]["coverage"]["mean"] <= 1 and row[name]["explored_m2"]["mean"] > 0
            result = json.loads((out / "runs" / method / "seed0" / f"eval_{name}.json").read_text())
            assert result["noisy_tv"] is (name == "noisy") and result["overall"]["episodes"] == 1
            assert row[name]["action_fractions"] == result["overall"]["action_fractions"]  # one seed: its own mix
        if method in BONUSES:
            assert row["kind"] == "learned" and row["run_sps"]["mean"] > 0
            assert len(row["curve"]["steps"]) == len(row["curve"]["mean"])
    for name in ("summary.json", "summary.md", "training_coverage.png", "heldout_clean.png", "heldout_noisy.png"):
        assert (out / name).stat().st_size > 0
    table = (out / "summary.md").read_text()
    assert all(f"| {m} |" in table for m in TINY.methods)


def test_a_rerun_only_runs_missing_jobs_and_refuses_other_settings(bench):
    out, _ = bench
    done = out / "runs" / "eme" / "seed0" / "eval_clean.json"
    before = done.stat().st_mtime_ns
    more = replace(TINY, methods=("eme", "random"), seeds=2)
    summary = run_benchmark(more, out, progress=False)
    assert done.stat().st_mtime_ns == before  # finished jobs are not redone
    assert (out / "runs" / "eme" / "seed1" / "eval_noisy.json").exists()
    assert len(summary["methods"]["eme"]["clean"]["per_seed"]) == 2
    with pytest.raises(ConfigError, match="different steps"):
        run_benchmark(replace(TINY, steps=64), out, progress=False)


def test_a_half_trained_run_resumes_from_its_checkpoint_and_speeds_are_measured(tmp_path):
    config = replace(TINY, methods=("eme",), steps=64, sps_rounds=1, sps_updates=1)
    run_benchmark(config, tmp_path, progress=False)
    run = tmp_path / "runs" / "eme" / "seed0"
    for name in ("train.json", "eval_clean.json", "eval_noisy.json"):  # as if killed after training
        (run / name).unlink()
    summary = run_benchmark(config, tmp_path, progress=False)
    rows = (run / "metrics.csv").read_text().strip().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]  # resumed at the end: no update repeated
    assert summary["methods"]["eme"]["clean"]["coverage"]["mean"] > 0
    row = summary["methods"]["eme"]  # side by side against plain PPO, in one process
    assert row["sps"] > 0 and row["cost_vs_ppo"] > 0 and summary["ppo_sps"] > 0 and summary["env_only_sps"] > 0
    assert "cost vs PPO" in (tmp_path / "summary.md").read_text()


def test_bad_methods_are_refused():
    with pytest.raises(ConfigError, match="unknown method"):
        replace(TINY, methods=("eme", "nope"))
    with pytest.raises(ConfigError, match="each method once"):
        replace(TINY, methods=("eme", "eme"))


def test_cli_names_a_bad_method_without_a_traceback(tmp_path, capsys):
    from eme_nav.cli import main

    assert main(["bench", "explore", "--methods", "eme,nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown method(s) nope" in err and "Traceback" not in err


def test_training_with_the_noisy_tv_is_a_setting_of_the_benchmark(tmp_path):
    config = replace(TINY, methods=("icm", "random"), train_noisy_tv=True)
    summary = run_benchmark(config, tmp_path, progress=False)
    trained = json.loads((tmp_path / "runs" / "icm" / "seed0" / "config.json").read_text())
    assert trained["noisy_tv"] is True and summary["config"]["train_noisy_tv"] is True
    clean = json.loads((tmp_path / "runs" / "icm" / "seed0" / "eval_clean.json").read_text())
    assert clean["noisy_tv"] is False  # evaluation sets the screen itself
    assert "with the Noisy-TV screen on" in (tmp_path / "summary.md").read_text()
    for row in summary["methods"].values():  # how much of the time the screen was in sight
        assert 0 <= row["noisy"]["screen_in_view"]["mean"] <= 1 and "screen_in_view" not in row["clean"]
    with pytest.raises(ConfigError, match="different train_noisy_tv"):
        run_benchmark(replace(config, train_noisy_tv=False), tmp_path, progress=False)
    # a benchmark written before the setting existed trained without the screen
    saved = json.loads((tmp_path / "benchmark.json").read_text())
    del saved["train_noisy_tv"]
    (tmp_path / "benchmark.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="different train_noisy_tv"):
        run_benchmark(config, tmp_path, progress=False)
