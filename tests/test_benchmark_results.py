"""What is computed from a benchmark's results and what of them is kept: runs' diagnostics, ablation rows,
the job store and a stored summary's plots (eme_nav.jobs.diagnostics, .ablation, .job_store)."""

from __future__ import annotations

import json
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pytest

from eme_nav.errors import ConfigError
from eme_nav.jobs import ablation, diagnostics, job_store
from eme_nav.jobs.explore_results import BenchmarkSummary

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = ROOT / "results" / "exploration-head-to-head"


def _write_run(run: Path, columns: dict[str, list[str]], finished: bool = True) -> None:
    run.mkdir(parents=True)
    keys = ["update", *columns]
    lines = [",".join(keys)] + [
        ",".join([str(k + 1), *(v[k] for v in columns.values())]) for k in range(len(next(iter(columns.values()))))
    ]
    (run / "metrics.csv").write_text("\n".join(lines) + "\n")
    if finished:
        (run / "train.json").write_text("{}")


def test_diagnostics_take_medians_by_third_and_skip_what_cannot_be_computed(tmp_path):
    bench = tmp_path / "bench"
    _write_run(
        bench / "runs" / "eme" / "seed0",
        {
            "approx_kl": ["1", "2", "3", "nan", "5", "7"],  # thirds: [1, 2] [3, nan] [5, 7]
            "clipfrac": ["0.1"] * 6,
            "grad_norm_policy": ["1", "2", "0", "1", "1", "1"],  # a zero actor norm: no ratio for that update
            "grad_norm_value": ["3", "2", "5", "4", "", ""],  # no value norm logged in the last third
            "bonus_scale_above_one": ["0.4"] * 6,
            "bonus_bootstrap": ["1", "1", "1", "1", "1", "1"],
            "bonus_target": ["2", "2", "4", "4", "0", "0"],
        },
    )
    _write_run(bench / "runs" / "eme" / "seed1", {k: ["9"] * 6 for k in ("approx_kl", "clipfrac", "grad_norm_policy")})
    _write_run(bench / "runs" / "eme" / "seed2", {"approx_kl": ["50"]}, finished=False)  # still training: left out
    _write_run(bench / "runs" / "random" / "seed0", {"episode_coverage": ["0.3"]})  # a reference agent
    one = diagnostics.diagnose(bench, seeds=1)["eme"]
    assert one["runs"] == 1 and set(diagnostics.diagnose(bench)) == {"eme"}
    assert [one["approx KL"][t]["mean"] for t in diagnostics.THIRDS] == [1.5, 3.0, 6.0]
    assert [one["value / policy gradient"][t]["mean"] for t in diagnostics.THIRDS] == [2.0, 4.0, None]
    assert [one["bootstrap / target"][t]["mean"] for t in diagnostics.THIRDS] == [0.5, 0.25, None]
    assert "d_E drift" not in one  # not logged by this run
    both = diagnostics.diagnose(bench)["eme"]
    assert both["runs"] == 2 and both["approx KL"]["first"] == {"mean": 5.25, "std": 3.75}  # runs' medians 1.5 and 9

    out = tmp_path / "d.json"
    result = diagnostics.diagnose(bench, seeds=1)
    diagnostics.write_json(result, out)
    assert json.loads(out.read_text())["eme"]["value / policy gradient"]["last"] == {"mean": None, "std": None}
    table = diagnostics.markdown(result)
    assert "| eme | 1 | 1.5 ± 0 / 3 ± 0 / 6 ± 0 |" in table and "| 2 ± 0 / 4 ± 0 / — |" in table
    with pytest.raises(ConfigError, match="no runs/ folder"):
        diagnostics.diagnose(tmp_path)  # not a benchmark folder


def _scores(level: float, seeds: int, houses: int = 2) -> list[list[float]]:
    return (level + 0.01 * np.arange(seeds)[:, None] + np.zeros((seeds, houses))).round(4).tolist()


def _summary(seeds: int, **levels: float) -> dict:
    """A summary.json as `bench explore` writes it, with made-up scores at the given levels."""
    methods = {}
    for method, level in levels.items():
        row: dict = {"kind": "learned", "seeds": seeds}
        for evaluation, shift in (("clean", 0.0), ("noisy", -0.02)):
            scores = _scores(level + shift, seeds)
            per_seed = np.mean(scores, 1).tolist()
            row[evaluation] = {
                "coverage": {"mean": float(np.mean(per_seed)), "std": float(np.std(per_seed))},
                "explored_m2": {"mean": 10.0, "std": 1.0},
                "per_seed": per_seed,
                "scores": scores,
                "iqm": {"value": float(np.mean(scores)), "ci": [0, 1]},
            }
        methods[method] = row
    houses = ["test_000", "test_001"]
    return {"config": {"seeds": seeds}, "houses": houses, "ppo_sps": None, "env_only_sps": None, "methods": methods}


def test_ablation_rows_compare_each_ablated_method_with_the_reference_on_the_same_seeds(tmp_path):
    reference = tmp_path / "reference_summary.json"
    reference.write_text(json.dumps(_summary(5, eme=0.30, ride=0.40, random=0.32)))
    ablated = tmp_path / "ablate"
    ablated.mkdir()
    (ablated / "summary.json").write_text(json.dumps(_summary(3, eme=0.50, **{"ride-noep": 0.30})))
    later = tmp_path / "later"  # a benchmark still running: no summary yet
    rows = ablation.compare(reference, [("row", ablated, "eme,ride-noep:ride"), ("later", later, "eme")])
    eme, ride, unfinished = rows
    assert eme["seeds"] == 3 and eme["as_benchmarked_iqm"]["value"] == pytest.approx(0.31, abs=1e-4)  # seeds 0-2
    assert eme["p_as_benchmarked_better"]["p"] == 0.0 and eme["reading"] == "ablated is better"
    assert ride["p_as_benchmarked_better"]["p"] == 1.0 and ride["reading"] == "as benchmarked is better"
    assert not unfinished["finished"]
    noisy = ablation.compare(reference, [("row", ablated, "eme")], evaluation="noisy")[0]
    assert noisy["as_benchmarked_iqm"]["value"] == pytest.approx(0.29, abs=1e-4)
    table = ablation.markdown(rows)
    assert table.splitlines()[3].startswith("| row | ride-noep (against ride) | ")
    assert "| later | eme | — | not finished | — | — |" in table
    assert ablation.plot(rows, tmp_path / "rows.png").stat().st_size > 1000
    with pytest.raises(ConfigError, match="no method 'icm'"):
        ablation.compare(reference, [("row", ablated, "icm")])
    with pytest.raises(ConfigError, match="names no method"):
        ablation.parse_pairs(" , ")
    (one,) = ablation.compare(reference, [("row", ablated, "eme")], without_houses=("test_001",))
    assert one["without_houses"] == ["test_001"] and one["reading"] == "ablated is better"
    with pytest.raises(ConfigError, match="no test house test_009"):
        ablation.compare(reference, [("row", ablated, "eme")], without_houses=("test_009",))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "summary.json").write_text(json.dumps({**_summary(3, eme=0.5), "houses": ["x", "y"]}))
    with pytest.raises(ConfigError, match="different test houses"):
        ablation.compare(reference, [("row", elsewhere, "eme")])
    more = tmp_path / "more_seeds"
    more.mkdir()
    (more / "summary.json").write_text(json.dumps(_summary(6, eme=0.5)))
    with pytest.raises(ConfigError, match="has 5 seeds"):
        ablation.compare(reference, [("row", more, "eme")])
    stored = tmp_path / "stored_stage"  # a stage kept in results/: its folder holds the summary alone
    stored.mkdir()
    (stored / "summary.json").write_text(reference.read_text())
    assert ablation.compare(stored, [("row", ablated, "eme")]) == ablation.compare(reference, [("row", ablated, "eme")])
    with pytest.raises(ConfigError, match="holds neither a benchmark's benchmark.json nor its summary.json"):
        ablation.compare(tmp_path / "later", [("row", ablated, "eme")])


def _benchmark(bench: Path, checkout: Path) -> None:
    """A 2-method, 2-seed benchmark (no curve points, no extra scenes) whose seed 1 of eme is cut off."""
    bench.mkdir(parents=True)
    config = {"methods": ["eme", "random"], "seeds": 2, "steps": 1024, "eval_points": 0, "recurrent": True}
    (bench / "benchmark.json").write_text(json.dumps(config))
    scene = f"{checkout}/scenes/test/test_000/test_000.glb"
    for method in ("eme", "random"):
        for seed in range(2):
            job = bench / "runs" / method / f"seed{seed}"
            job.mkdir(parents=True)
            episode = {"coverage": 0.3, "curve": [0.1, 0.2, 0.3]}  # the per-step trace no summary reads
            result = {"per_scene": {scene: {"coverage": {"mean": 0.3}}}, "episodes": [episode]}
            for name in ("eval_clean.json", "eval_noisy.json"):
                if not (method == "eme" and seed == 1 and name == "eval_noisy.json"):
                    (job / name).write_text(json.dumps(result))
            if method == "eme":
                (job / "train.json").write_text("{}")
                (job / "metrics.csv").write_text("update\n1\n")
                (job / "ckpt.pt").write_bytes(b"a checkpoint")


def test_the_job_store_keeps_finished_jobs_small_and_puts_them_back_without_overwriting(tmp_path):
    checkout = tmp_path / "checkout"
    _benchmark(tmp_path / "runs" / "bench", checkout)
    archive = tmp_path / "store" / "jobs.tar.xz"
    assert job_store.save(tmp_path / "runs", archive, relative_to=[checkout]) == 3  # eme seed 1 is unfinished
    files = job_store.read_store(archive)
    assert "bench/benchmark.json" in files and "bench/runs/eme/seed0/metrics.csv" in files
    assert not any(n.endswith(".pt") for n in files) and not any("eme/seed1" in n for n in files)
    stored = json.loads(files["bench/runs/eme/seed0/eval_clean.json"])
    assert list(stored["per_scene"]) == ["scenes/test/test_000/test_000.glb"]  # no machine's folder in the store
    assert "curve" not in stored["episodes"][0]
    first = archive.read_bytes()
    assert job_store.save(tmp_path / "runs", archive, relative_to=[checkout]) == 3
    assert archive.read_bytes() == first  # the same jobs give the same archive, byte for byte

    folder = tmp_path / "folder_store"
    assert job_store.save(tmp_path / "runs", folder) == 3
    assert job_store.read_store(folder).keys() == files.keys()
    fresh = tmp_path / "fresh"
    assert job_store.restore(archive, fresh) == len(files) and job_store.restore(archive, fresh) == 0
    kept = fresh / "bench" / "runs" / "random" / "seed0" / "eval_clean.json"
    kept.write_text("{}")
    assert job_store.restore(folder, fresh) == 0 and kept.read_text() == "{}"  # never over a file that is there
    assert job_store.restore(tmp_path / "no_store_yet.tar.xz", fresh) == 0

    shutil.rmtree(tmp_path / "runs" / "bench" / "runs" / "random")  # a lost run folder: its stored jobs stay
    assert job_store.save(tmp_path / "runs", archive) == 1
    assert job_store.read_store(archive).keys() == files.keys()
    with pytest.raises(ConfigError, match="not a folder"):
        job_store.save(tmp_path / "missing", archive)


def test_an_archive_that_reaches_outside_its_store_is_refused(tmp_path):
    archive = tmp_path / "evil.tar.xz"
    with tarfile.open(archive, "w:xz") as tar:
        (tmp_path / "x").write_text("x")
        tar.add(tmp_path / "x", arcname="../outside.json")
    with pytest.raises(ConfigError, match="outside the store"):
        job_store.restore(archive, tmp_path / "runs")
    assert not (tmp_path / "outside.json").exists()


def _numbers(value, path: str = "") -> dict[str, object]:
    """A summary's values by their path, less the bootstrap intervals (they depend on the bootstrap's
    implementation and its random draws)."""
    if isinstance(value, dict):
        items = [(f"{path}/{k}", v) for k, v in value.items() if k not in ("ci", "mean_ci")]
    elif isinstance(value, list):
        items = [(f"{path}[{i}]", v) for i, v in enumerate(value)]
    else:
        return {path: value}
    return {p: n for key, v in items for p, n in _numbers(v, key).items()}


def test_the_stored_jobs_reproduce_the_committed_summary(tmp_path):
    """results/'s archive holds what `bench explore` needs: restored, the benchmark summarises to its summary.json
    (the same scores and means; the IQMs and probabilities to their last digit but one)."""
    stage = "ablate_coef_0.05"  # the smallest stored benchmark
    assert job_store.restore(CAMPAIGN / "jobs.tar.xz", tmp_path / "runs") > 0
    benchmark = tmp_path / "runs" / stage
    with pytest.raises(ConfigError, match="inside"):
        job_store.summarize_finished(benchmark, benchmark / "interim")
    assert job_store.summarize_finished(benchmark, tmp_path / "summary") == 3
    written = json.loads((tmp_path / "summary" / "summary.json").read_text())
    committed = json.loads((CAMPAIGN / stage / "summary.json").read_text())
    assert "interim" not in written
    written, committed = _numbers(written["methods"]), _numbers(committed["methods"])
    assert written.keys() == committed.keys()
    assert written == {k: pytest.approx(v, abs=2e-4) if isinstance(v, float) else v for k, v in committed.items()}

    (benchmark / "runs" / "random" / "seed2" / "eval_noisy.json").unlink()  # seed 2 not finished for every method
    assert job_store.summarize_finished(benchmark, tmp_path / "interim") == 2
    interim = json.loads((tmp_path / "interim" / "summary.json").read_text())["interim"]
    assert interim == {"finished_seeds": 2, "of_seeds": 3, "benchmark": str(benchmark)}
    (benchmark / "runs" / "random" / "seed0" / "eval_noisy.json").unlink()
    with pytest.raises(ConfigError, match="seed 0 is not finished yet for random"):
        job_store.summarize_finished(benchmark, tmp_path / "none")


def test_a_stored_summary_is_drawn_again(tmp_path):
    written = job_store.redraw_summary(CAMPAIGN / "ablate_coef_0.05" / "summary.json", tmp_path)
    assert {p.name for p in written} >= {"summary.json", "summary.md", "heldout_iqm.png", "heldout_curve.png"}
    assert (tmp_path / "summary.md").read_text() == (CAMPAIGN / "ablate_coef_0.05" / "summary.md").read_text()
    with pytest.raises(ConfigError, match="does not know"):
        config = {"methods": ["eme"], "extra_test_scenes": [], "newer_setting": 1}
        BenchmarkSummary(config=config, ppo_sps=None, env_only_sps=None, methods={}).settings()
