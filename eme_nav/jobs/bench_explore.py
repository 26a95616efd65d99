"""The head-to-head benchmark: every method, same PPO, same budget, same seeds; reward-free exploration or a goal
task with its reward.

For each learned method and seed: train on the train split, then evaluate on the test split
(scenes never seen in training) and on its Noisy-TV variant; evaluate the checkpoints kept along
the way on the test split (the held-out learning curve) and the final policy on any extra unseen
scenes. The reference agents (``random``, ``frontier``, on goal tasks ``shortest-path``) are only
evaluated. Seed ``s`` trains with seed ``s`` and is evaluated with eval seed ``s`` — the same start
poses for every method, so seeds are paired across methods.

Methods are compared on a (seeds x test houses) score matrix with the IQM, stratified-bootstrap
intervals and the probability of improvement (:mod:`eme_nav.statistics`): of coverage, and on a goal task of
success and SPL too.

Every job (one method and seed, or the side-by-side speed measurement) writes its results
atomically into its own folder and is skipped when they exist, so a killed benchmark picks up
where it was (a half-trained run resumes from its last checkpoint), and jobs can run in
parallel processes.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import fields, replace
from multiprocessing import get_context
from pathlib import Path

from tqdm import tqdm

from eme_nav.bonus.registry import BONUSES
from eme_nav.errors import ConfigError
from eme_nav.jobs.explore_config import ExploreBenchConfig, curve_path, extra_path, job_dir, job_done
from eme_nav.jobs.explore_report import write_summary
from eme_nav.jobs.explore_results import BenchmarkSummary, CurvePoint
from eme_nav.jobs.explore_summary import summarize
from eme_nav.records import to_json
from eme_nav.rl.hardware import Hardware, available_cores
from eme_nav.training.config import TrainConfig, changed_settings
from eme_nav.training.evaluate import PolicyAgent, evaluate
from eme_nav.training.results import EvalResult
from eme_nav.training.run_folder import CHECKPOINT, kept_checkpoint, read_metrics, write_json_atomic
from eme_nav.training.train import train


def run_benchmark(
    config: ExploreBenchConfig, out: str | Path, progress: bool = True, hardware: Hardware = Hardware()
) -> BenchmarkSummary:
    """Run (or finish) every job, then write ``summary.json``, ``summary.md`` and the plots.

    ``hardware`` is how the jobs compute (each run records it); with several workers each gets
    an equal share of the cores unless ``hardware.torch_threads`` says otherwise."""
    config.check_test_episodes()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_same_config(config, out / "benchmark.json")
    # seed-major: a partly finished benchmark already has whole seeds of every method
    jobs = [(m, s) for s in range(config.seeds) for m in config.methods if not job_done(config, out, m, s)]
    if config.sps_rounds and not (out / "sps.json").exists():
        _measure_sps(config, out, hardware)  # alone, before the parallel jobs, so the speeds are not disturbed
    bar = tqdm(total=len(jobs), unit="job", desc="bench explore", disable=not progress)
    if config.workers == 1:
        for method, seed in jobs:
            _run_job(config, out, method, seed, hardware)
            bar.update()
    else:
        share = hardware.torch_threads or max(1, available_cores() // config.workers)
        worker_hardware = replace(hardware, torch_threads=share)
        with ProcessPoolExecutor(config.workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(_run_job, config, out, m, s, worker_hardware): (m, s) for m, s in jobs}
            for future in as_completed(futures):
                future.result()  # a failed job stops the benchmark with its error
                bar.update()
    bar.close()
    summary = summarize(config, out)
    write_summary(config, summary, out)
    return summary


# may change between sessions (added extra scenes are evaluated, the rest is kept)
RESUMABLE = ("methods", "seeds", "workers", "extra", "sps_rounds", "sps_updates", "extra_test_scenes")


def _check_same_config(config: ExploreBenchConfig, path: Path) -> None:
    if path.exists():
        saved = ExploreBenchConfig.from_json(json.loads(path.read_text()), str(path))
        per_job = ("bonus.name", "run.seed", "run.keep_checkpoints")  # each job sets its own
        differs = [f"train.{n}" for n in changed_settings(saved.train, config.train) if n not in per_job]
        differs += [f.name for f in fields(ExploreBenchConfig) if f.name not in (*RESUMABLE, "train")
                    and getattr(saved, f.name) != getattr(config, f.name)]  # fmt: skip
        if differs:
            raise ConfigError(
                f"{path} was written with different {', '.join(differs)}; "
                "resume with the same settings or use a new --out"
            )
    write_json_atomic(config.to_json(), path)


def _run_job(config: ExploreBenchConfig, out: Path, method: str, seed: int, hardware: Hardware) -> None:
    """Train (resuming a half-done run) and run every missing evaluation of one method and seed."""
    d = job_dir(out, method, seed)
    d.mkdir(parents=True, exist_ok=True)
    if method in config.agents:
        agent, env_config = config.agents[method](), config.train_config("none", seed).env_config()
    else:
        cfg = config.train_config(method, seed)
        if not (d / "train.json").exists():
            started = (d / CHECKPOINT).exists()  # else a run killed before its first checkpoint: start it again
            ckpt = train(cfg, d, resume=started, overwrite=not started, progress=False, hardware=hardware)
            rows = read_metrics(d)
            write_json_atomic(
                {
                    "global_step": int(rows[-1]["global_step"]),
                    "sps": _run_sps(rows),
                    "coef": cfg.coef,
                    "checkpoint": ckpt.name,
                    "hardware": hardware.describe(),
                },
                d / "train.json",
            )
        agent, env_config = PolicyAgent(d / CHECKPOINT, hardware), cfg.env_config()
    for name, noisy in (("clean", False), ("noisy", True)):
        if not (d / f"eval_{name}.json").exists():
            settings = config.eval_settings(seed, noisy_tv=noisy)
            result = evaluate(agent, settings, env_config, out=d / f"eval_{name}", progress=False)
            write_json_atomic(result.to_json(), d / f"eval_{name}.json")
    if method in BONUSES:
        _curve_points(config, d, cfg, hardware)
    for scene in config.extra_test_scenes:
        path = extra_path(d, scene)
        if not path.exists():
            # sampled episodes (goals drawn by the task's rules): the test split's episode file is not for them
            settings = replace(config.eval_settings(seed), scenes=scene, data_root=None, episodes_file=None,
                               first_episodes=None)  # fmt: skip
            result = evaluate(agent, settings, env_config, out=path.with_suffix(""), progress=False)
            write_json_atomic(result.to_json(), path)


def _curve_points(config: ExploreBenchConfig, run: Path, cfg: TrainConfig, hardware: Hardware) -> None:
    """Each kept checkpoint's clean test-split coverage, one JSON per point, missing ones only.

    The last point is the final policy, already evaluated with ``episodes`` episodes: it is
    copied from ``eval_clean.json`` rather than evaluated again."""
    for update in cfg.run.keep_checkpoints:
        path = curve_path(run, update)
        if path.exists():
            continue
        if update == cfg.num_updates:
            result = EvalResult.read(run / "eval_clean.json")
        else:
            agent = PolicyAgent(kept_checkpoint(run, update), hardware)
            settings = config.eval_settings(cfg.run.seed, episodes=config.curve_episodes)
            result = evaluate(agent, settings, cfg.env_config(), progress=False)
        path.parent.mkdir(exist_ok=True)
        point = CurvePoint(
            update=update,
            global_step=update * cfg.env.num_envs * cfg.ppo.num_steps,
            episodes_per_scene=result.episodes_per_scene,
            overall=result.overall,
            per_scene=result.per_scene,
        )
        write_json_atomic(to_json(point), path)


def _run_sps(rows: list[dict]) -> float:
    """Steps/s of a run after its first update (a warm-up), from the run's own phase timings."""
    timed = rows[1:] or rows
    seconds = sum(
        sum(float(r[k]) for k in ("time_rollout_s", "time_bonus_compute_s", "time_ppo_s", "time_bonus_update_s"))
        for r in timed
    )
    steps = int(rows[-1]["global_step"]) - (int(rows[0]["global_step"]) if len(rows) > 1 else 0)
    return round(steps / seconds, 1) if seconds > 0 else float("nan")


def _measure_sps(config: ExploreBenchConfig, out: Path, hardware: Hardware) -> None:
    """Every learned method's training speed against plain PPO, side by side in one process."""
    from eme_nav.jobs.bench_train import bench_train

    bonuses = ("none", *[m for m in config.learned if m != "none"])
    result = bench_train(
        config.train, updates=config.sps_updates, rounds=config.sps_rounds, bonuses=bonuses, hardware=hardware
    )
    write_json_atomic({k: v for k, v in result.items() if k != "table"}, out / "sps.json")
