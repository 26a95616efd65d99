"""One timed million-step run as the JSON the benchmarks page reads.

Usage (from the repository root, after the run):
    python experiments/million-steps/summarise.py TIME_LOG RUN OUT.json --bonus noveld --commit SHA

TIME_LOG is what ``/usr/bin/time -v`` printed, RUN the run folder (its ``metrics.csv``); the metrics are
copied beside OUT.json as ``<bonus>_metrics.csv.gz``.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import json
import re
import shutil
import statistics
from pathlib import Path

PHASES = ("time_rollout_env_s", "time_rollout_policy_s", "time_bonus_compute_s", "time_ppo_s",
          "time_bonus_update_s", "time_update_s")  # fmt: skip


def time_fields(log: str) -> dict:
    def field(name: str) -> str:
        return re.search(rf"{re.escape(name)}: (.+)", log).group(1).strip()

    clock = field("Elapsed (wall clock) time (h:mm:ss or m:ss)")
    parts = [float(p) for p in clock.split(":")]
    wall = sum(p * 60**k for k, p in enumerate(reversed(parts)))
    return {
        "wall_clock": clock,
        "user_s": float(field("User time (seconds)")),
        "system_s": float(field("System time (seconds)")),
        "cpu_percent_of_one_core": int(field("Percent of CPU this job got").rstrip("%")),
        "max_rss_mb": round(int(field("Maximum resident set size (kbytes)")) / 1024),
        "wall_s": wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("time_log", type=Path)
    ap.add_argument("run", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--bonus", required=True)
    ap.add_argument("--commit", required=True)
    ap.add_argument("--date", required=True)
    ap.add_argument("--note", default="the machine otherwise idle")
    args = ap.parse_args()
    rows = list(csv.DictReader((args.run / "metrics.csv").open()))
    steps = int(float(rows[-1]["global_step"]))
    timed = time_fields(args.time_log.read_text())
    weight = [float(r["time_update_s"]) for r in rows]

    def busy(col: str) -> float:
        return round(sum(float(r[col]) * w for r, w in zip(rows, weight)) / sum(weight), 3)

    out = {
        "command": f"eme-nav train --bonus {args.bonus} --scenes train --total-steps 1000000 --seed 0 --out RUN",
        "measured_with": f"/usr/bin/time -v; {args.note}",
        "code_commit": args.commit,
        "machine": "2 cores of an AMD EPYC (AVX2), 24 GB",
        "date": args.date,
        "steps": steps,
        "updates": len(rows),
        **timed,
        "steps_per_s": round(steps / timed["wall_s"], 1),
        "updates_wall_s": round(sum(weight), 1),
        "cores_busy_over_updates": {k: busy(c) for k, c in
                                    (("all", "cores_busy"), ("rollout", "cores_busy_rollout"),
                                     ("learn", "cores_busy_learn"))},  # fmt: skip
        "cores_busy_over_updates_how": "each update's logged cores_busy (its CPU time over its wall time and the 2 "
        f"cores), weighted by time_update_s, from {args.bonus}_metrics.csv.gz",
        "seconds_per_update_median": {p: round(statistics.median(float(r[p]) for r in rows), 3) for p in PHASES},
    }
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    with (args.run / "metrics.csv").open("rb") as src, gzip.open(args.out.parent / f"{args.bonus}_metrics.csv.gz",
                                                                  "wb") as dst:  # fmt: skip
        shutil.copyfileobj(src, dst)


if __name__ == "__main__":
    main()
