"""A benchmark's finished jobs kept as data, so that a run folder lost between sessions resumes.

A benchmark is a folder that ``eme-nav bench explore --out`` wrote: its ``benchmark.json`` and one
job folder ``runs/<method>/seed<k>/`` per method and seed. :func:`save` copies, for every finished
job (all its evaluations written) of every benchmark under a folder of benchmarks, the small files
``bench explore`` reads back — ``train.json``, ``metrics.csv`` and the evaluation, curve and
extra-scene JSONs — without checkpoints, maps or the evaluation episodes' per-step coverage traces
(95 % of an evaluation's bytes; no summary reads them), into a *store*: a folder, or one
``.tar.xz`` archive. :func:`restore` puts them back where ``bench explore`` looks, never over a
file that is there, so the benchmark skips those jobs and runs the rest. Unfinished jobs are not
kept: they retrain.

:func:`summarize_finished` writes a benchmark's own summary over the seeds every method has
finished (a benchmark runs seed-major), outside the folder a running benchmark owns;
:func:`redraw_summary` writes a stored ``summary.json``'s tables and plots again.
"""

from __future__ import annotations

import io
import json
import lzma
import os
import tarfile
from collections.abc import Iterable, Iterator
from dataclasses import replace
from pathlib import Path, PurePosixPath
from typing import Any

from eme_nav.errors import ConfigError
from eme_nav.jobs.explore_config import finished_seeds, job_done, saved_config
from eme_nav.jobs.explore_report import write_summary
from eme_nav.jobs.explore_results import BenchmarkSummary, Interim
from eme_nav.jobs.explore_summary import summarize

KEPT = ("train.json", "metrics.csv", "eval_clean.json", "eval_noisy.json", "curve/*.json", "extra/*.json")
ARCHIVE = ".tar.xz"


def is_archive(store: Path) -> bool:
    """Whether a store is one ``.tar.xz`` archive (otherwise it is a folder)."""
    return store.name.endswith(ARCHIVE)


def finished_jobs(runs: Path) -> Iterator[tuple[Path, Path]]:
    """(benchmark folder, job folder) of every finished job of every benchmark directly under ``runs``."""
    for bench in sorted(p.parent for p in runs.glob("*/benchmark.json")):
        config = saved_config(bench)
        for method in config.methods:
            for seed in range(config.seeds):
                if job_done(config, bench, method, seed):
                    yield bench, bench / "runs" / method / f"seed{seed}"


def relative_paths(value: Any, roots: tuple[str, ...]) -> Any:
    """``value`` (parsed JSON) with every string that names a path inside one of ``roots`` made relative to it."""
    if isinstance(value, dict):
        return {relative_paths(k, roots): relative_paths(v, roots) for k, v in value.items()}
    if isinstance(value, list):
        return [relative_paths(v, roots) for v in value]
    if isinstance(value, str):
        for root in roots:
            if value == root or value.startswith(root + "/"):
                return value[len(root) + 1 :] or "."
    return value


def _stored_bytes(path: Path, roots: tuple[str, ...]) -> bytes:
    """A job file as it is stored: JSON without per-step coverage traces, with paths made relative."""
    if path.suffix != ".json":
        return path.read_bytes()
    result = json.loads(path.read_text())
    for episode in result.get("episodes", []) if isinstance(result, dict) else []:
        episode.pop("curve", None)
    return json.dumps(relative_paths(result, roots), indent=2).encode()


def job_files(runs: Path, relative_to: Iterable[Path] = ()) -> tuple[dict[str, bytes], int]:
    """The files :func:`save` stores, by their path under ``runs``, and how many finished jobs they hold.

    ``relative_to``: folders (e.g. the checkouts that ran the jobs) inside which path strings, such as
    the evaluated scenes' files, are written relative to the folder, so the store names no machine's folders."""
    roots = tuple(str(Path(r).resolve()) for r in relative_to)
    files: dict[str, bytes] = {}
    jobs = 0
    for bench, job in finished_jobs(runs):
        name = (bench / "benchmark.json").relative_to(runs).as_posix()
        files.setdefault(name, (bench / "benchmark.json").read_bytes())
        for pattern in KEPT:
            for path in sorted(job.glob(pattern)):
                files[path.relative_to(runs).as_posix()] = _stored_bytes(path, roots)
        jobs += 1
    return files, jobs


def read_store(store: Path) -> dict[str, bytes]:
    """Every file of a store (folder or archive) by its relative path; an absent store is empty."""
    if not store.exists():
        return {}
    if not is_archive(store):
        return {p.relative_to(store).as_posix(): p.read_bytes() for p in sorted(store.rglob("*")) if p.is_file()}
    files = {}
    with tarfile.open(store, "r:xz") as tar:
        for member in tar.getmembers():
            if member.isfile():
                data = tar.extractfile(member)  # None only for members that are not regular files
                if data is None:
                    raise ConfigError(f"{store}: archive member {member.name} has no file data")
                files[_safe_name(member.name, store)] = data.read()
    return files


def _safe_name(name: str, store: Path) -> str:
    path = PurePosixPath(name)
    if path.is_absolute() or ".." in path.parts:
        raise ConfigError(f"{store} holds {name!r}, a path outside the store: it is not a job store")
    return path.as_posix()


def write_archive(files: dict[str, bytes], archive: Path) -> None:
    """``files`` as one ``.tar.xz``, byte for byte the same for the same files (sorted, no dates or owners),
    written to a temporary file and renamed, so an interrupted write leaves the old archive."""
    archive.parent.mkdir(parents=True, exist_ok=True)
    tmp = archive.with_name(archive.name + ".tmp")
    try:
        with tarfile.open(tmp, "w:xz", preset=9 | lzma.PRESET_EXTREME, format=tarfile.PAX_FORMAT) as tar:
            for name in sorted(files):
                info = tarfile.TarInfo(name)
                info.size, info.mode, info.mtime = len(files[name]), 0o644, 0
                tar.addfile(info, io.BytesIO(files[name]))
        os.replace(tmp, archive)
    finally:
        tmp.unlink(missing_ok=True)


def save(runs: Path, store: Path, relative_to: Iterable[Path] = ()) -> int:
    """Store every finished job's small files from the benchmarks under ``runs``; returns how many jobs.

    A folder store gets the files copied in; an archive is rewritten with the new files added to (or
    replacing) those it held, so jobs stored earlier whose run folders are gone stay in it. ``relative_to``:
    as in :func:`job_files`."""
    if not runs.is_dir():
        raise ConfigError(f"{runs} is not a folder: give the folder that holds the benchmarks' --out folders")
    files, jobs = job_files(runs, relative_to)
    if is_archive(store):
        write_archive({**read_store(store), **files}, store)
    else:
        for name, data in files.items():
            dest = store / name
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
    return jobs


def restore(store: Path, runs: Path) -> int:
    """Copy a store's files back under ``runs``, keeping any file already there; returns how many were copied.
    A store not made yet has nothing to restore."""
    copied = 0
    for name, data in read_store(store).items():
        dest = runs / name
        if not dest.exists():
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
            copied += 1
    return copied


def summarize_finished(benchmark: Path, out: Path) -> int:
    """Write the benchmark's summary (``summary.json``, ``summary.md``, plots) over seeds 0..n-1, the largest
    n that every method has finished, into ``out``, which must lie outside the benchmark's folder (a running
    benchmark owns it); returns n. The summary says it is interim while seeds are missing."""
    if out.resolve().is_relative_to(benchmark.resolve()):
        raise ConfigError(
            f"--out {out} is inside {benchmark}, which the running benchmark writes: choose a folder outside it"
        )
    try:
        config = saved_config(benchmark)
    except OSError as exc:
        raise ConfigError(f"{benchmark}: no readable benchmark.json ({exc.strerror or exc})") from exc
    n = finished_seeds(config, benchmark)
    if n == 0:
        waiting = [m for m in config.methods if not job_done(config, benchmark, m, 0)]
        raise ConfigError(f"{benchmark}: seed 0 is not finished yet for {', '.join(waiting)}")
    finished = replace(config, seeds=n)
    summary = summarize(finished, benchmark)
    if n < config.seeds:
        summary = summary.with_interim(Interim(finished_seeds=n, of_seeds=config.seeds, benchmark=str(benchmark)))
    write_summary(finished, summary, out)
    return n


def redraw_summary(summary_path: Path, out: Path) -> list[Path]:
    """A stored ``summary.json``'s ``summary.md`` and plots, drawn again into ``out`` by this version's code,
    with the summary beside them; returns the files written."""
    summary = BenchmarkSummary.read(summary_path)
    write_summary(summary.settings(), summary, out)
    return [out / "summary.json", out / "summary.md", *sorted(out.glob("*.png"))]
