"""``eme-nav bench distributed``: training steps/s on 1 process against R DD-PPO ranks, side by side.

Each variant is a real ``eme-nav train`` run with the same total environments and torch
threads: one process with E envs on T threads, or ``torchrun`` with R ranks of E/R envs on T/R
threads each. Rounds interleave the variants so that load on a shared machine hits each. The
seconds per update come from the runs' own metrics (the first update, which loads scenes and
warms up, is dropped); the all-reduce's share is rank 0's time inside all-reduces (gradients and
running statistics) over its update.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from eme_nav.errors import EmeNavError
from eme_nav.jobs.distributed_config import DistributedBenchConfig
from eme_nav.options import to_dict
from eme_nav.training.run_folder import read_metrics

PHASES = ("time_rollout_s", "time_bonus_compute_s", "time_ppo_s", "time_bonus_update_s")
LEARNING = ("time_bonus_compute_s", "time_ppo_s", "time_bonus_update_s")


def _command(config: DistributedBenchConfig, bonus: str, ranks: int, out: Path, sync_frac: float = 0.0) -> list[str]:
    """``eme-nav train`` of the variant's settings (written beside the run as ``settings.json``), under torchrun
    with ``ranks`` ranks above one."""
    settings = out.with_name(out.name + "_settings.json")
    settings.write_text(json.dumps(to_dict(config.variant(bonus, ranks, sync_frac))))
    threads = str(config.threads // ranks)
    train = [
        "-m",
        "eme_nav",
        "train",
        "--config",
        str(settings),
        "--torch-threads",
        threads,
        "--quiet",
        "--out",
        str(out),
    ]
    if ranks == 1:
        return [sys.executable, *train]
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(ranks), *train]


def _measure(config: DistributedBenchConfig, bonus: str, ranks: int, sync_frac: float, root: Path, label: str) -> dict:
    out = root / label
    done = subprocess.run(_command(config, bonus, ranks, out, sync_frac), capture_output=True, text=True)
    if done.returncode != 0:
        raise EmeNavError(f"bench distributed: the {ranks}-rank {bonus} run failed:\n{done.stderr[-2000:]}")
    rows = read_metrics(out)[1:]  # the first update loads scenes and warms up
    seconds = np.array([sum(float(r[k]) for k in PHASES) for r in rows])
    learning = np.array([sum(float(r[k]) for k in LEARNING) for r in rows])
    reduce = np.array([float(r.get("time_allreduce_s") or 0.0) for r in rows])
    # the steps each update collected (fewer than planned where preemption cut a rollout short)
    planned = config.train.env.num_envs * config.train.ppo.num_steps
    steps = np.array([float(r.get("steps_collected") or planned) for r in rows])
    return {
        "steps_per_s": float(np.median(steps / seconds)),
        "update_s": float(np.median(seconds)),
        "learning_s": float(np.median(learning)),
        "allreduce_s": float(np.median(reduce)),
        "steps_per_update": float(np.median(steps)),
    }


def bench_distributed(config: DistributedBenchConfig, progress: bool = True) -> dict:
    """Measure every (bonus, ranks) variant ``rounds`` times, interleaved; medians over rounds and
    the ratio of each rank count's steps/s to one process's."""
    samples: dict[tuple[str, int, float], list[dict]] = {}
    variants = [(ranks, frac) for ranks in config.ranks for frac in (config.sync_fracs if ranks > 1 else (0.0,))]
    with tempfile.TemporaryDirectory(prefix="eme_bench_dist_") as tmp:
        for k in range(config.rounds):
            for bonus in config.bonuses:
                for ranks, frac in variants:
                    if progress:
                        print(
                            f"round {k + 1}/{config.rounds}: {bonus} on {ranks} rank(s)"
                            + (f", --sync-frac {frac}" if frac else ""),
                            file=sys.stderr,
                            flush=True,
                        )
                    samples.setdefault((bonus, ranks, frac), []).append(
                        _measure(config, bonus, ranks, frac, Path(tmp), f"{bonus}_{ranks}_{frac}_{k}")
                    )
    rows = []
    for (bonus, ranks, frac), runs in samples.items():
        med = {key: float(np.median([r[key] for r in runs])) for key in runs[0]}
        base = float(np.median([r["steps_per_s"] for r in samples[(bonus, min(config.ranks), 0.0)]]))
        rows.append(
            {
                "bonus": bonus,
                "ranks": ranks,
                "sync_frac": frac,
                "envs_per_rank": config.train.env.num_envs // ranks,
                "threads_per_rank": config.threads // ranks,
                **{k: round(v, 3) for k, v in med.items()},
                "vs_one_process": round(med["steps_per_s"] / base, 3),
                "allreduce_share_of_update": round(med["allreduce_s"] / med["update_s"], 4),
                "allreduce_share_of_learning": round(med["allreduce_s"] / med["learning_s"], 4),
            }
        )
    return {"config": config.to_json(), "rows": rows, "table": _table(rows)}


def _table(rows: list[dict]) -> str:
    lines = [
        "| bonus | ranks x envs (threads) | sync-frac | steps/update | steps/s | vs 1 process | s/update "
        "| all-reduce s | share of update | share of learning |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['bonus']} | {r['ranks']} x {r['envs_per_rank']} ({r['threads_per_rank']}) | "
            f"{r['sync_frac'] or 'off'} | {r['steps_per_update']:.0f} | {r['steps_per_s']:.0f} | "
            f"{r['vs_one_process']:.2f}x | {r['update_s']:.2f} | {r['allreduce_s']:.3f} | "
            f"{100 * r['allreduce_share_of_update']:.1f} % | {100 * r['allreduce_share_of_learning']:.1f} % |"
        )
    return "\n".join(lines)
