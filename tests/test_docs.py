"""The docs' relative links lead somewhere (every linked file exists and every #anchor is a heading there), in the
README, docs/ (reports included) and the READMEs of experiments/ and results/; reports lead with their evidence."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [
    ROOT / "README.md",
    *sorted(p for folder in ("docs", "experiments", "results") for p in (ROOT / folder).rglob("*.md")),
]
REPORTS = sorted((ROOT / "docs" / "reports").glob("*.md"))
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", page.read_text()).splitlines():
        if line.startswith("#"):
            base = slug(line.lstrip("#"))
            n = seen.get(base, 0)
            seen[base] = n + 1
            out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(page: Path) -> list[str]:
    return [t for t in LINK.findall(FENCE.sub("", page.read_text())) if not re.match(r"[a-z]+:", t)]


def test_slugs_follow_github():
    assert slug("What EME's bonus measures (our code first)") == "what-emes-bonus-measures-our-code-first"
    assert (
        slug("The learner (`eme_nav/rl`, `eme_nav/training/train.py`)")
        == "the-learner-eme_navrl-eme_navtrainingtrainpy"
    )


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_and_anchor_exists(page):
    broken = []
    for target in links(page):
        path, _, anchor = target.partition("#")
        linked = (page.parent / path).resolve() if path else page
        if not linked.exists():
            broken.append(f"{target}: no file {linked.relative_to(ROOT) if linked.is_relative_to(ROOT) else linked}")
        elif anchor and linked.suffix == ".md" and anchor not in anchors(linked):
            broken.append(f"{target}: no heading #{anchor} in {linked.name}")
    assert not broken, f"{page.name}: " + "; ".join(broken)


def test_there_are_dated_reports():
    assert REPORTS and all(re.fullmatch(r"\d{4}-\d{2}-\d{2}-[a-z0-9-]+\.md", p.name) for p in REPORTS)


@pytest.mark.parametrize("report", REPORTS, ids=lambda p: p.name)
def test_a_report_opens_with_a_figure_and_a_table_and_links_its_data(report):
    """A dated report leads with what it found (a figure, then a table) and links its evidence in results/."""
    text = FENCE.sub("", report.read_text())
    body = [line for line in text.splitlines()[1:] if line.strip()]  # after the title
    assert body[0].startswith("!["), f"{report.name} does not open with a figure"
    first_table = next(k for k, line in enumerate(body) if line.startswith("|"))
    caption = " ".join(body[1:first_table])
    assert len(caption) < 600, f"{report.name}: its first table comes after {len(caption)} characters of text"
    assert any("results/" in target for target in links(report)), f"{report.name} links no data in results/"


def test_the_docs_index_lists_every_report():
    listed = {Path(t).name for t in links(ROOT / "docs" / "results.md") if t.startswith("reports/")}
    assert listed >= {p.name for p in REPORTS}


# the tasks page's reference-agent table: (label, task's set, agent) in the order it lists them
NAVIGATION_AGENTS = [
    ("shortest-path", "pointnav", "shortest-path"),
    ("random", "pointnav", "random"),
    ("shortest-path", "objectnav", "shortest-path"),
    ("frontier", "objectnav", "frontier"),
    ("random", "objectnav", "random"),
]


def navigation_block() -> str:
    from eme_nav.training.results import EvalResult, navigation_table

    data = ROOT / "results" / "navigation-agents"
    results = {f"{label} ({name}:test)": EvalResult.read(data / f"{name}_test_{agent}.json")
               for label, name, agent in NAVIGATION_AGENTS}  # fmt: skip
    return navigation_table(results)


def test_the_tasks_page_table_is_generated_from_its_results():
    page = (ROOT / "docs" / "tasks.md").read_text()
    block = page.split("<!-- agents:start -->\n", 1)[1].split("<!-- agents:end -->", 1)[0]
    assert block.strip() == navigation_block(), (
        "docs/tasks.md: put navigation_block() (tests/test_docs.py) between its markers"
    )


def difficulty_block() -> str:
    """The tasks page's calibration table: every stage of results/goal-difficulty (reward, geodesic range) with
    PPO alone, random and the oracle's success and SPL on the stage's test episodes."""
    from eme_nav.jobs.explore_results import BenchmarkSummary

    rows = ["| reward | geodesic (m) | method | seeds x houses | success IQM [95% CI] | success mean [95% CI] "
            "| SPL IQM [95% CI] |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    stages = sorted((ROOT / "results" / "goal-difficulty").glob("*/summary.json"), key=_stage_order)
    for path in stages:
        summary = BenchmarkSummary.read(path)
        env = summary.settings().train.env
        for m, r in summary.methods.items():
            nav = r.clean.navigation or {}
            success, spl = nav["success"], nav["spl"]
            cells = [_cell(success.iqm.value, success.iqm.ci), _cell(success.mean.mean, success.mean_ci),
                     _cell(spl.iqm.value, spl.iqm.ci)]  # fmt: skip
            size = f"{r.seeds} x {len(summary.houses or [])}"
            rows.append(f"| {env.reward} | {env.min_geodesic:g}-{env.max_geodesic:g} | {m} | {size} | "
                        + " | ".join(cells) + " |")  # fmt: skip
    return "\n".join(rows)


def _stage_order(path: Path) -> tuple[str, float, float]:
    reward, _, span = path.parent.name.partition("_")
    lo, _, hi = span.removesuffix("m").partition("-")
    return reward, float(hi), float(lo)


def _cell(value: float, ci: list[float]) -> str:
    return f"{value:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def test_the_tasks_page_difficulty_table_is_generated_from_its_results():
    page = (ROOT / "docs" / "tasks.md").read_text()
    block = page.split("<!-- difficulty:start -->\n", 1)[1].split("<!-- difficulty:end -->", 1)[0]
    assert block.strip() == difficulty_block(), (
        "docs/tasks.md: put difficulty_block() (tests/test_docs.py) between its markers"
    )
