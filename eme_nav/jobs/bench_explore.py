"""The head-to-head benchmark: every method, reward-free, same PPO, same budget, same seeds.

For each learned method and seed: train on the train split, then evaluate on the test split
(scenes never seen in training) and on its Noisy-TV variant. The reference agents (``random``,
``frontier``) are only evaluated. Seed ``s`` trains with seed ``s`` and is evaluated with
eval seed ``s`` — the same start poses for every method, so seeds are paired across methods.

Every job (one method and seed, or the side-by-side speed measurement) writes its results
atomically into its own folder and is skipped when they exist, so a killed benchmark picks up
where it was (a half-trained run resumes from its last checkpoint), and jobs can run in
parallel processes.
"""

from __future__ import annotations

import csv
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from eme_nav.agents import AGENTS
from eme_nav.bonus.registry import BONUSES, default_coef
from eme_nav.errors import ConfigError
from eme_nav.rl.hardware import Hardware, available_cores
from eme_nav.rl.ppo import PPOConfig
from eme_nav.training.evaluate import PolicyAgent, evaluate
from eme_nav.training.train import CHECKPOINT, TrainConfig, train, write_json_atomic
from eme_nav.viz.plots import plot_bars, plot_curves

DEFAULT_METHODS = ("eme", "eme-static", "eme-ep", "icm", "rnd", "ride", "noveld", "e3b", "liberty", "random", "frontier")


@dataclass(frozen=True)
class ExploreBenchConfig:
    """One benchmark.

    Attributes:
        methods: learned bonuses (names in ``BONUSES``; ``none`` is PPO without a bonus) and
            reference agents (``random``, ``frontier``), in table order.
        seeds: seeds 0 .. seeds-1 for every method.
        steps: training steps per learned run (over all envs).
        envs: training envs. resolution: image size of the policy and the bonus.
        train_scenes / test_scenes: split names or folders.
        episodes: evaluation episodes per test scene (run side by side), of ``episode_steps``.
        lr / entropy_coef: PPO overrides (``None``: the paper's Table 8, as every other setting).
        rollout_steps: PPO rollout length (128, Table 8; tiny benchmarks shorten it).
        train_noisy_tv: train with the Noisy-TV screen in every training scene (the trap met
            while learning); evaluation is run clean and with the screen either way.
        reward: the training reward besides the bonus: ``none`` (reward-free, the benchmark's
            setting) or ``coverage`` (new m² per step; with ``none`` as the method, plain PPO
            on the task reward).
        sps_rounds / sps_updates: the side-by-side speed measurement of every bonus (0 rounds
            skips it).
        workers: parallel processes for the jobs.
    """

    methods: tuple[str, ...] = DEFAULT_METHODS
    seeds: int = 3
    steps: int = 51_200
    envs: int = 8
    resolution: int = 64
    train_scenes: str = "train"
    test_scenes: str = "test"
    episodes: int = 3
    episode_steps: int = 500
    lr: float | None = None
    entropy_coef: float | None = None
    rollout_steps: int = 128
    train_noisy_tv: bool = False
    reward: str = "none"
    sps_rounds: int = 1
    sps_updates: int = 2
    workers: int = 1
    extra: dict = field(default_factory=dict)  # recorded as given, for provenance (e.g. the command)

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in BONUSES and m not in AGENTS]
        if unknown:
            raise ConfigError(f"unknown method(s) {', '.join(unknown)}: choose from {', '.join((*BONUSES, *AGENTS))}")
        if len(set(self.methods)) != len(self.methods) or not self.methods:
            raise ConfigError(f"--methods must name each method once, got {','.join(self.methods)}")
        if self.reward not in ("none", "coverage"):
            raise ConfigError(f"--reward {self.reward!r}: use none or coverage")
        if self.seeds < 1 or self.workers < 1 or self.episodes < 1 or self.sps_rounds < 0:
            raise ConfigError("--seeds, --workers and --episodes must be >= 1 (and --sps-rounds >= 0)")

    @property
    def learned(self) -> tuple[str, ...]:
        return tuple(m for m in self.methods if m in BONUSES)

    def train_config(self, method: str, seed: int) -> TrainConfig:
        base = PPOConfig()
        ppo = PPOConfig(num_steps=self.rollout_steps, lr=base.lr if self.lr is None else self.lr,
                        entropy_coef=base.entropy_coef if self.entropy_coef is None else self.entropy_coef,
                        num_minibatches=min(base.num_minibatches, self.envs * self.rollout_steps // 2))
        return TrainConfig(scenes=self.train_scenes, bonus=method, total_steps=self.steps, num_envs=self.envs, seed=seed,
                           resolution=self.resolution, episode_steps=self.episode_steps, noisy_tv=self.train_noisy_tv,
                           reward=self.reward, ppo=ppo)


def run_benchmark(config: ExploreBenchConfig, out: str | Path, progress: bool = True, hardware: Hardware = Hardware()) -> dict:
    """Run (or finish) every job, then write ``summary.json``, ``summary.md`` and the plots.

    ``hardware`` is how the jobs compute (each run records it); with several workers each gets
    an equal share of the cores unless ``hardware.torch_threads`` says otherwise."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_same_config(config, out / "benchmark.json")
    # seed-major: a partly finished benchmark already has whole seeds of every method
    jobs = [(m, s) for s in range(config.seeds) for m in config.methods if not _job_done(out, m, s)]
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
    write_json_atomic(summary, out / "summary.json")
    _write_atomic(out / "summary.md", summary_markdown(config, summary))
    _plots(config, summary, out)
    return summary


def _check_same_config(config: ExploreBenchConfig, path: Path) -> None:
    data = asdict(config)
    data["methods"] = list(config.methods)
    if path.exists():
        saved = json.loads(path.read_text())
        keep = ("methods", "seeds", "workers", "extra", "sps_rounds", "sps_updates")  # may change between sessions
        defaults = asdict(ExploreBenchConfig())  # a setting added since the file was written had its default
        differs = [k for k in data if k not in keep and saved.get(k, defaults[k]) != data[k]]
        if differs:
            raise ConfigError(f"{path} was written with different {', '.join(differs)}; "
                              "resume with the same settings or use a new --out")
    write_json_atomic(data, path)


def _job_dir(out: Path, method: str, seed: int) -> Path:
    return out / "runs" / method / f"seed{seed}"


def _job_done(out: Path, method: str, seed: int) -> bool:
    d = _job_dir(out, method, seed)
    return (d / "eval_clean.json").exists() and (d / "eval_noisy.json").exists()


def _run_job(config: ExploreBenchConfig, out: Path, method: str, seed: int, hardware: Hardware) -> None:
    """Train (resuming a half-done run) and evaluate one method and seed."""
    d = _job_dir(out, method, seed)
    d.mkdir(parents=True, exist_ok=True)
    if method in AGENTS:
        agent, env_config = AGENTS[method](), config.train_config("none", seed).env_config()
    else:
        cfg = config.train_config(method, seed)
        if not (d / "train.json").exists():
            ckpt = train(cfg, d, resume=(d / CHECKPOINT).exists(), progress=False, hardware=hardware)
            rows = _rows(d / "metrics.csv")
            write_json_atomic({"global_step": int(rows[-1]["global_step"]), "sps": _run_sps(rows), "coef": cfg.coef,
                               "checkpoint": ckpt.name, "hardware": hardware.describe()}, d / "train.json")
        agent, env_config = PolicyAgent(d / CHECKPOINT, hardware), cfg.env_config()
    for name, noisy in (("clean", False), ("noisy", True)):
        if not (d / f"eval_{name}.json").exists():
            result = evaluate(agent, config.test_scenes, config.episodes, seed, env_config, out=d / f"eval_{name}",
                              progress=False, episode_steps=config.episode_steps, noisy_tv=noisy)
            write_json_atomic(result, d / f"eval_{name}.json")


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _run_sps(rows: list[dict]) -> float:
    """Steps/s of a run after its first update (a warm-up), from the run's own phase timings."""
    timed = rows[1:] or rows
    seconds = sum(sum(float(r[k]) for k in ("time_rollout_s", "time_bonus_compute_s", "time_ppo_s", "time_bonus_update_s"))
                  for r in timed)
    steps = int(rows[-1]["global_step"]) - (int(rows[0]["global_step"]) if len(rows) > 1 else 0)
    return round(steps / seconds, 1) if seconds > 0 else float("nan")


def _measure_sps(config: ExploreBenchConfig, out: Path, hardware: Hardware) -> None:
    """Every learned method's training speed against plain PPO, side by side in one process."""
    from eme_nav.jobs.bench_train import bench_train

    bonuses = ("none", *[m for m in config.learned if m != "none"])
    result = bench_train(config.train_scenes, envs=config.envs, resolution=config.resolution, updates=config.sps_updates,
                         rounds=config.sps_rounds, bonuses=bonuses, hardware=hardware)
    write_json_atomic({k: v for k, v in result.items() if k != "table"}, out / "sps.json")


def _mean_std(values: list[float]) -> dict[str, float]:
    return {"mean": round(float(np.mean(values)), 4), "std": round(float(np.std(values)), 4)}


def summarize(config: ExploreBenchConfig, out: Path) -> dict:
    """Per method: held-out coverage ratio and m² (mean ± std over seeds), clean and Noisy-TV,
    training speed, and the training-coverage curve."""
    sps = json.loads((out / "sps.json").read_text())["sps"] if (out / "sps.json").exists() else {}
    methods = {}
    for m in config.methods:
        row: dict = {"kind": "agent" if m in AGENTS else "learned", "seeds": config.seeds}
        for name in ("clean", "noisy"):
            evals = [json.loads((_job_dir(out, m, s) / f"eval_{name}.json").read_text()) for s in range(config.seeds)]
            row[name] = {"coverage": _mean_std([e["overall"]["coverage"]["mean"] for e in evals]),
                         "explored_m2": _mean_std([e["overall"]["explored_m2"]["mean"] for e in evals]),
                         "per_seed": [e["overall"]["coverage"]["mean"] for e in evals]}
            screens = [e["overall"].get("screen_in_view") for e in evals]
            if all(screens):  # only Noisy-TV evaluations measure it (and none written before it existed)
                row[name]["screen_in_view"] = _mean_std([sc["mean"] for sc in screens])
            mixes = [e["overall"].get("action_fractions") for e in evals]
            if all(mixes):  # evaluations written before action counts existed have none
                row[name]["action_fractions"] = {a: round(float(np.mean([mx[a] for mx in mixes])), 4) for a in mixes[0]}
        if m not in AGENTS:
            runs = [json.loads((_job_dir(out, m, s) / "train.json").read_text()) for s in range(config.seeds)]
            row["coef"] = default_coef(m) if not runs else runs[0]["coef"]
            row["run_sps"] = _mean_std([r["sps"] for r in runs])
            if m in sps:
                row["sps"] = sps[m]
                row["cost_vs_ppo"] = round(sps["none"] / sps[m], 3) if "none" in sps else None
            row["curve"] = _training_curve([_rows(_job_dir(out, m, s) / "metrics.csv") for s in range(config.seeds)])
        methods[m] = row
    return {"config": {**asdict(config), "methods": list(config.methods)}, "ppo_sps": sps.get("none"),
            "env_only_sps": sps.get("env_only"), "methods": methods}


def _training_curve(runs: list[list[dict]], points: int = 25) -> dict:
    """Finished training episodes' coverage against steps, on a common grid (mean ± std over seeds)."""
    last = min(int(rows[-1]["global_step"]) for rows in runs)
    grid = np.linspace(0, last, points)
    ys = []
    for rows in runs:
        xs = np.array([int(r["global_step"]) for r in rows], float)
        cov = np.array([float(r["episode_coverage"]) if r["episode_coverage"] not in ("", "nan") else math.nan for r in rows])
        ok = np.isfinite(cov)
        ys.append(np.interp(grid, xs[ok], cov[ok]) if ok.any() else np.full(points, math.nan))
    ys = np.array(ys)
    return {"steps": grid.round().astype(int).tolist(), "mean": np.round(np.nanmean(ys, 0), 4).tolist() if np.isfinite(ys).any()
            else [None] * points, "std": np.round(np.nanstd(ys, 0), 4).tolist() if np.isfinite(ys).any() else [None] * points,
            "per_seed": np.round(ys, 4).tolist()}


def _pm(d: dict, digits: int = 3) -> str:
    return f"{d['mean']:.{digits}f} ± {d['std']:.{digits}f}"


def summary_markdown(config: ExploreBenchConfig, summary: dict) -> str:
    c = config
    lines = [
        f"Held-out coverage after {c.steps:,} {'reward-free ' if c.reward == 'none' else ''}training steps ({c.envs} envs, {c.resolution}x{c.resolution} RGB-D) "
        f"on `{c.train_scenes}`{' with the Noisy-TV screen on' if c.train_noisy_tv else ''}"
        f"{' with the coverage reward' if c.reward == 'coverage' else ''}; "
        f"evaluated on `{c.test_scenes}`, {c.episodes} episodes of {c.episode_steps} steps per scene; "
        f"mean ± std over {c.seeds} seeds (seed s trains with seed s and evaluates with eval seed s). "
        "Noisy-TV in view: the share of evaluation steps with the screen in sight.",
        "",
        "| method | coverage | explored m² | Noisy-TV coverage | Noisy-TV m² | Noisy-TV in view | forward moves | train steps/s "
        "| cost vs PPO |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m, r in summary["methods"].items():
        speed = f"{r['sps']:.0f}" if "sps" in r else "—"
        cost = f"{r['cost_vs_ppo']:.2f}x" if r.get("cost_vs_ppo") else "—"
        mix = r["clean"].get("action_fractions")
        forward = f"{mix['move_forward']:.0%}" if mix else "—"
        screen = r["noisy"].get("screen_in_view")
        in_view = f"{screen['mean']:.0%} ± {screen['std']:.0%}" if screen else "—"
        lines.append(f"| {m} | {_pm(r['clean']['coverage'])} | {_pm(r['clean']['explored_m2'], 1)} | "
                     f"{_pm(r['noisy']['coverage'])} | {_pm(r['noisy']['explored_m2'], 1)} | {in_view} | {forward} | "
                     f"{speed} | {cost} |")
    if summary.get("ppo_sps"):
        lines += ["", f"Training speed measured side by side in one process before the jobs: plain PPO "
                  f"{summary['ppo_sps']:.0f} steps/s, the environment alone {summary['env_only_sps']:.0f} steps/s."]
    return "\n".join(lines) + "\n"


def _plots(config: ExploreBenchConfig, summary: dict, out: Path) -> None:
    methods = summary["methods"]
    curves = {m: np.array(r["curve"]["per_seed"], float) for m, r in methods.items() if "curve" in r}
    if curves:
        plot_curves(curves, out / "training_coverage.png", "training steps", "episode coverage (train scenes)",
                    "coverage during training (mean ± std over seeds)",
                    x={m: np.array(methods[m]["curve"]["steps"]) for m in curves})
    for name, title in (("clean", "held-out coverage"), ("noisy", "held-out coverage, Noisy-TV")):
        plot_bars({m: (r[name]["coverage"]["mean"], r[name]["coverage"]["std"]) for m, r in methods.items()},
                  out / f"heldout_{name}.png", "coverage ratio", f"{title} ({config.test_scenes})")


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
