"""Repository rules that are easy to break silently: layering, CI running the README's commands, what git keeps,
no machine's paths, citations of public sources only, and the size of the docs and the data."""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "eme_nav"
# Each layer may import only itself and the layers before it (the brief's one-way architecture).
LAYERS = [
    "errors",
    "options",
    "records",
    "statistics",
    "scene",
    "render",
    "sim",
    "env",
    "agents",
    "rl",
    "bonus",
    "viz",
    "training",
    "top",
]
TOP = {"cli", "jobs", "__main__"}


def _layer(module: str) -> str:
    parts = module.split(".")
    if parts[0] != "eme_nav" or len(parts) == 1:
        return "top"
    name = parts[1]
    return "top" if name in TOP else name


def test_lower_layers_never_import_higher_ones():
    problems = []
    for path in PACKAGE.rglob("*.py"):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts).replace(".__init__", "")
        own = LAYERS.index(_layer(module))
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                if name.startswith("eme_nav.") and LAYERS.index(_layer(name)) > own:
                    problems.append(f"{module} imports {name}")
    assert not problems, problems


def _fenced_commands(text: str) -> list[str]:
    return [
        line.strip()
        for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S)
        for line in block.splitlines()
        if line.strip()
    ]


def test_ci_runs_exactly_the_readme_setup_and_test_commands():
    readme = _fenced_commands((ROOT / "README.md").read_text())
    install, test = readme[0], readme[1]
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert install in ci and test in ci
    assert ci.index(install) < ci.index(test)


GIT = pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs a git checkout")


@GIT
def test_git_keeps_the_results_and_ignores_the_campaigns_work():
    """A campaign works under the ignored runs/ (worktrees, venvs, run folders); what it keeps goes to results/."""
    kept = ["results/exploration-head-to-head/jobs.tar.xz", "results/some_campaign/stage/summary.json"]
    for path in kept:
        assert subprocess.run(["git", "check-ignore", "-q", path], cwd=ROOT).returncode == 1, path
    for path in ("runs/exploration-head-to-head/code/README.md", "runs/h2h/benchmark.json"):
        assert subprocess.run(["git", "check-ignore", "-q", path], cwd=ROOT).returncode == 0, path


def _repository_files() -> list[Path]:
    """Tracked files and untracked ones git does not ignore, as they are on disk (a deleted one is left out)."""
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.decode()
    return sorted({ROOT / name for name in listed.split("\0") if name and (ROOT / name).is_file()})


def _text(data: bytes) -> str | None:
    return None if b"\0" in data[:8192] else data.decode("utf-8", errors="replace")


# a path that names one machine's folders: a home, root's home or a machine's work or mount folder; only as
# the start of a path (not one inside a relative path or a URL)
MACHINE_PATH = re.compile(r"(?<![\w.~/-])" + "/(?:work|root|mnt|scratch|Users/[^/\\s]+|home/[^/\\s]+)/")
# a scratch folder stored as the location of data: acceptable in a command a reader runs, never in the data
SCRATCH_PATH = re.compile(r"(?<![\w.~/-])" + "/" + "tmp/")
DATA = {".json", ".jsonl", ".csv"}


def _path_problems(name: str, text: str, data: bool) -> list[str]:
    problems = []
    for pattern in (MACHINE_PATH, SCRATCH_PATH) if data else (MACHINE_PATH,):
        for match in pattern.finditer(text):
            line = text.count("\n", 0, match.start()) + 1
            problems.append(f"{name}:{line}: {text[match.start() : match.start() + 60].splitlines()[0]}")
    return problems


def test_the_path_patterns_tell_a_machines_folders_from_relative_paths():
    named = ["/" + "root/x", "cd /" + "work/main", '"/' + 'home/alice/data"', "/" + "Users/bob/x"]
    assert all(MACHINE_PATH.search(s) for s in named)
    # built from pieces, so that this file names no such path itself
    relative = ["../" + "work/x", "runs/" + "work/x", "https://example.org/" + "home/alice/", "~/" + "home/x/"]
    relative += ["/homework/", "/proc/stat"]
    assert not any(MACHINE_PATH.search(s) for s in relative)
    assert SCRATCH_PATH.search('"scenes": "/' + 'tmp/hetero"') and not SCRATCH_PATH.search("a/" + "tmp/b")


@GIT
def test_no_file_names_a_machines_folders():
    """Paths in the code, docs and data are relative (to the repository, a script's folder or the checkout that
    ran a job); data files and the archives' members name no scratch folder either."""
    problems = []
    for path in _repository_files():
        name = path.relative_to(ROOT).as_posix()
        if name.endswith(".tar.xz"):
            with tarfile.open(path, "r:xz") as tar:
                for member in tar.getmembers():
                    text = _text(tar.extractfile(member).read()) if member.isfile() else None
                    if text is not None:
                        problems += _path_problems(f"{name}:{member.name}", text, data=True)
            continue
        text = _text(path.read_bytes())
        if text is not None:
            problems += _path_problems(name, text, data=path.suffix in DATA or name.startswith("results/"))
    assert not problems, "\n".join(problems[:40])


# the project's own issue tracker and an outside notes file are no source a reader can open: docs and code cite
# the EME paper, a public source (paper, repository, habitat's docs) or a doc of this repository instead
CITATION = re.compile(r"\bissues?[\s_-]*#?\d+|field[\s_-]*notes|shared/reference", re.I)
CITING = ("README.md", "pyproject.toml", "docs/", "eme_nav/", "experiments/", "results/", "tools/")
CITING_SUFFIXES = {".md", ".py", ".sh", ".toml", ".txt", ".json", ""}


def _cites(name: str, path: Path) -> bool:
    """Whether a file's citations are checked: the README, docs, the package, experiments, tools, the data's READMEs."""
    if name.startswith("results/"):
        return path.name == "README.md"
    return name.startswith(CITING) and path.suffix in CITING_SUFFIXES


@GIT
def test_docs_and_code_cite_no_issue_numbers_or_outside_notes():
    problems = []
    for path in _repository_files():
        name = path.relative_to(ROOT).as_posix()
        if not _cites(name, path):
            continue
        text = path.read_text(errors="replace")
        for match in CITATION.finditer(text):
            line = text.count("\n", 0, match.start()) + 1
            problems.append(f"{name}:{line}: {match.group(0)!r}")
    assert not problems, "\n".join(problems)


def _size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file() and "__pycache__" not in p.parts)


@pytest.mark.parametrize(("folder", "budget_mb"), [("docs", 4), ("results", 6)])
def test_docs_and_results_stay_within_their_size_budget(folder, budget_mb):
    """docs/ holds summaries and figures; results/ the data, raw jobs compressed (results/README.md's budget)."""
    size = _size(ROOT / folder)
    assert size < budget_mb * 2**20, f"{folder}/ is {size / 2**20:.1f} MB, over its {budget_mb} MB budget"
