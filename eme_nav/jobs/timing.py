"""Timing helpers the benchmarks share: interleaved rates, resident memory."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from eme_nav.rl.hardware import torch_threads

MATMUL = 2048  # the square float32 matrix product whose rate is the machine's practical peak


def rss_mb() -> float:
    """Resident memory of this process in MB (Linux /proc; 0 elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def interleaved(runs: dict[str, Callable[[], None]], seconds: float, rounds: int = 7) -> dict[str, float]:
    """Calls per second of each function: the median over ``rounds`` slices, the functions taking
    turns, so that a burst of load on a shared machine hits one slice of each, not one function."""
    return {name: float(np.median(r)) for name, r in _slice_rates(runs, seconds, rounds).items()}


def _slice_rates(runs: dict[str, Callable[[], None]], seconds: float, rounds: int) -> dict[str, list[float]]:
    """Each function's calls per second in each of ``rounds`` slices of ``seconds / rounds``, taking turns."""
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for fn in runs.values():  # warm-up: JIT compilation, caches
        fn()
    for _ in range(rounds):
        for name, fn in runs.items():
            calls, start = 0, time.perf_counter()
            end = start + seconds / rounds
            while True:
                fn()
                calls += 1
                now = time.perf_counter()
                if now >= end:
                    break
            rates[name].append(calls / (now - start))
    return rates


def matmul(device: torch.device) -> Callable[[], None]:
    """One ``MATMUL`` x ``MATMUL`` float32 matrix product on ``device``."""
    big = torch.rand(MATMUL, MATMUL, device=device)

    def product() -> None:
        torch.matmul(big, big)

    return product


def matmul_gflop_per_s(calls_per_s: float) -> float:
    return round(2 * MATMUL**3 / 1e9 * calls_per_s, 1)


def fp32_peak_gflop_per_s(device: torch.device, threads: int, seconds: float = 2.0) -> float:
    """The machine's practical float32 peak on ``threads`` threads: a large matrix product's GFLOP/s in its
    best slice (a peak is what the machine reaches; a slice slowed by a neighbour says nothing about it)."""
    with torch_threads(threads):
        return matmul_gflop_per_s(max(_slice_rates({"matmul": matmul(device)}, seconds, 7)["matmul"]))
