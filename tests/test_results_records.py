"""Results as typed records (eme_nav.records): every stored result file reads into its record and writes
back the same data, and a file that is not one gets an error naming the file and the key."""

from __future__ import annotations

import json
import re
import tarfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from eme_nav.jobs.explore_results import BenchmarkSummary, CurvePoint
from eme_nav.records import RecordError, from_json, to_json
from eme_nav.training.results import Episode, EvalResult, MeanStd

ROOT = Path(__file__).resolve().parents[1]
SUMMARIES = sorted(ROOT.glob("results/**/summary.json"))
EVALUATIONS = sorted(ROOT.glob("results/single-runs/eval_*.json"))


def test_every_stored_summary_round_trips_and_its_settings_read():
    assert len(SUMMARIES) >= 15  # every campaign's stages, from the flat layout of the first to today's
    for path in SUMMARIES:
        data = json.loads(path.read_text())
        summary = BenchmarkSummary.from_json(data, str(path))
        assert summary.to_json() == data, path
        assert summary.settings().seeds == len(next(iter(summary.methods.values())).clean.per_seed)


def test_every_stored_evaluation_round_trips():
    assert EVALUATIONS
    for path in EVALUATIONS:
        data = json.loads(path.read_text())
        assert EvalResult.read(path).to_json() == data, path
    with tarfile.open(ROOT / "results" / "exploration-head-to-head" / "jobs.tar.xz") as tar:
        members = [m for m in tar.getmembers() if m.name.startswith("ablate_coef_0.05/runs/eme/seed0/")]
        for member in members:
            if not member.name.endswith(".json") or member.name.endswith("train.json"):
                continue
            data = json.loads(tar.extractfile(member).read())  # type: ignore[union-attr]
            record = CurvePoint if "/curve/" in member.name else EvalResult
            assert to_json(from_json(record, data, member.name)) == data, member.name


def test_an_evaluation_summarises_its_episodes():
    def episode(scene: str, coverage: float, forward: int) -> Episode:
        actions = {"stop": 0, "move_forward": forward, "turn_left": 10 - forward, "turn_right": 0}
        return Episode(scene=scene, index=0, coverage=coverage, explored_m2=10 * coverage, explorable_m2=10.0,
                       steps=10, collisions=0, actions=actions, screen_in_view=None, curve=[0.0, coverage])  # fmt: skip

    result = EvalResult.of(
        [episode("a/a.glb", 0.2, 2), episode("a/a.glb", 0.4, 8), episode("b/b.glb", 0.9, 10)],
        seed=0,
        episodes_per_scene=2,
        episode_steps=10,
        noisy_tv=False,
    )
    assert result.per_scene["a/a.glb"].coverage == MeanStd(0.3, 0.1)
    assert result.coverage_by_scene() == {"a/a.glb": 0.3, "b/b.glb": 0.9}
    assert result.overall.episodes == 3 and result.overall.coverage.mean == 0.5
    assert result.overall.action_fractions == {
        "stop": 0.0,
        "move_forward": 0.6667,
        "turn_left": 0.3333,
        "turn_right": 0.0,
    }
    assert result.overall.screen_in_view is None and "screen_in_view" not in result.to_json()["overall"]
    data = result.to_json()
    assert data["episodes"][0]["screen_in_view"] is None  # a field without a default is written, null included
    assert "episode_id" not in data["episodes"][0]  # an optional one is left out while it is None
    assert EvalResult.from_json(data) == result
    assert "episodes" not in result.without_episodes().to_json()


@dataclass(frozen=True)
class _Point:
    x: float
    tags: list[str]
    note: str | None = None


def test_a_file_that_is_not_the_record_names_the_file_and_the_key(tmp_path):
    assert from_json(_Point, {"x": 1, "tags": ["a"]}, "f") == _Point(1, ["a"])
    for data, message in (
        ({"x": 1.0}, r"f: missing key\(s\) tags of a _Point"),
        ({"x": 1.0, "tags": [], "colour": "red"}, r"f: unknown key\(s\) colour"),
        ({"x": "one", "tags": []}, r"f.x: expected a number, got 'one'"),
        ({"x": True, "tags": []}, r"f.x: expected a number"),
        ({"x": 1.0, "tags": [3]}, r"f.tags\[0\]: expected str, got 3"),
        ({"x": 1.0, "tags": "a"}, r"f.tags: expected a list"),
        ({"x": None, "tags": []}, r"f.x: a value is missing"),
    ):
        with pytest.raises(RecordError, match=message):
            from_json(_Point, data, "f")
    bad = tmp_path / "eval.json"
    bad.write_text('{"overall": {}}')
    with pytest.raises(RecordError, match=re.escape(f"{bad}: missing key(s) per_scene, seed")):
        EvalResult.read(bad)
    bad.write_text("not json")
    with pytest.raises(RecordError, match=re.escape(f"{bad}: not a readable evaluation result")):
        EvalResult.read(bad)
