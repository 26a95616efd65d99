"""The README's results block, generated from a benchmark's summary.json (eme_nav.jobs.report)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from eme_nav.errors import ConfigError
from eme_nav.jobs.explore_results import BenchmarkSummary
from eme_nav.jobs.report import (
    END,
    MAX_BLOCK,
    START,
    comparison_sentence,
    iqm_table,
    leader_sentence,
    readme_results,
    results_block,
    update_readme,
)

ROOT = Path(__file__).resolve().parents[1]
CLEAN = ROOT / "results" / "exploration-head-to-head" / "clean" / "summary.json"
# what the README's block shows (README-relative links)
FIGURE = "docs/reports/img/clean/heldout_iqm.png"
REPORT = "docs/reports/2026-12-17-reward-free-head-to-head.md"


def _row(kind: str, iqm: float, ci: tuple[float, float], p_random: tuple[float, float, float] | None = None) -> dict:
    spread = {"mean": iqm, "std": 0.01}
    clean: dict = {"coverage": spread, "explored_m2": spread, "per_seed": [iqm] * 3}
    clean.update(iqm={"value": iqm, "ci": list(ci)}, prob_improvement={})
    if p_random:
        clean["prob_improvement"]["random"] = {"p": p_random[0], "ci": list(p_random[1:])}
    return {"kind": kind, "seeds": 3, "clean": clean, "noisy": clean}


def _summary(**methods: dict) -> BenchmarkSummary:
    config = {"steps": 1024, "seeds": 3, "reward": "none"}
    return BenchmarkSummary.from_json(
        {"config": config, "houses": ["a", "b"], "ppo_sps": None, "env_only_sps": None, "methods": methods}
    )


@pytest.fixture(scope="module")
def clean() -> BenchmarkSummary:
    return BenchmarkSummary.read(CLEAN)


def test_the_block_is_a_short_table_a_figure_two_sentences_and_the_reports_link(clean):
    block = results_block(clean, FIGURE, REPORT)
    assert len(block) < MAX_BLOCK == 1500
    rows = [line for line in block.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(rows) == len(clean.methods)  # every method, best first
    iqms = [float(r.split("|")[2].split()[0]) for r in rows]
    assert iqms == sorted(iqms, reverse=True)
    assert "| NovelD | 0.557 [0.508, 0.607] |" in rows and "| EME | 0.304 [0.287, 0.320] |" in rows
    assert f"![held-out coverage, IQM with 95 % intervals]({FIGURE})" in block
    assert f"[the report]({REPORT})" in block
    assert "NovelD covers the most (IQM 0.557 [0.508, 0.607]), its interval clear of every other" in block
    assert "EME is not told apart from random (IQM 0.304 [0.287, 0.320] against 0.317 [0.286, 0.351]" in block
    assert "51,200 reward-free training steps, 5 seeds" in block and "8 unseen test houses" in block


def test_the_readme_shows_the_block_its_summary_generates(clean):
    """The README's numbers are generated, never typed: rerun `eme-nav report` after a new summary."""
    readme = (ROOT / "README.md").read_text()
    shown = readme.split(START)[1].split(END)[0].strip()
    assert shown == results_block(clean, FIGURE, REPORT)


def test_the_sentences_follow_the_intervals():
    summary = _summary(
        noveld=_row("learned", 0.50, (0.45, 0.55), (0.9, 0.8, 0.97)),
        icm=_row("learned", 0.47, (0.44, 0.50), (0.8, 0.6, 0.9)),
        e3b=_row("learned", 0.46, (0.43, 0.52), (0.8, 0.6, 0.9)),
        eme=_row("learned", 0.20, (0.18, 0.22), (0.1, 0.02, 0.2)),
        random=_row("agent", 0.30, (0.28, 0.33)),
        frontier=_row("agent", 0.98, (0.97, 0.99)),  # a reference agent is never the leader
    )
    assert leader_sentence(summary) == (
        "Among the learned methods NovelD covers the most (IQM 0.500 [0.450, 0.550]), its interval overlapping "
        "ICM and E3B's."
    )
    assert comparison_sentence(summary).startswith("EME covers less than random (IQM 0.200 [0.180, 0.220] against")
    assert "covers more than random" in comparison_sentence(summary, "noveld")
    assert "P(E3B > random) = 0.80 [0.60, 0.90]" in comparison_sentence(summary, "e3b")
    with pytest.raises(ConfigError, match="no method 'rnd'"):
        comparison_sentence(summary, "rnd")
    with pytest.raises(ConfigError, match="no learned method"):
        leader_sentence(_summary(random=_row("agent", 0.3, (0.2, 0.4))))
    assert iqm_table(summary).splitlines()[2] == "| frontier (true map) | 0.980 [0.970, 0.990] |"


def test_a_block_too_long_for_a_headline_is_refused(clean):
    with pytest.raises(ConfigError, match="over the 1500"):
        results_block(clean, "x" * 600, REPORT)


def test_the_readme_gets_the_block_between_its_markers_atomically(tmp_path, clean):
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n{START}\nold findings\n{END}\nafter\n")
    assert update_readme(readme, "new block") is True
    assert readme.read_text() == f"# title\n\nbefore\n{START}\nnew block\n{END}\nafter\n"
    assert update_readme(readme, "new block") is False  # already there: the file is left alone
    assert [p.name for p in tmp_path.iterdir()] == ["README.md"]  # no temporary left behind

    for broken in ("no markers\n", f"{END}\n{START}\n", f"{START}\n{START}\n{END}\n"):
        readme.write_text(broken)
        with pytest.raises(ConfigError, match="results:start"):
            update_readme(readme, "block")
        assert readme.read_text() == broken
    readme.write_text(f"{START}\n{END}\n")
    with pytest.raises(ConfigError, match="must not contain"):
        update_readme(readme, f"{START} sneaked in")


def test_readme_results_writes_the_block_only_with_links_that_lead_somewhere(tmp_path, clean):
    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps(clean.to_json()))
    readme = tmp_path / "README.md"
    readme.write_text(f"{START}\n{END}\n")
    (tmp_path / "fig.png").write_bytes(b"png")
    with pytest.raises(ConfigError, match="report.md is not a file"):
        readme_results(summary, readme, "fig.png", "report.md")
    (tmp_path / "report.md").write_text("# report\n")
    assert readme_results(summary, readme, "fig.png", "report.md#reading") is True
    assert "![held-out coverage, IQM with 95 % intervals](fig.png)" in readme.read_text()
    other = copy.deepcopy(clean.to_json())
    other["methods"]["eme"]["clean"]["iqm"]["value"] = 0.9
    summary.write_text(json.dumps(other))
    assert readme_results(summary, readme, "fig.png", "report.md") is True
    assert "| EME | 0.900" in readme.read_text()
