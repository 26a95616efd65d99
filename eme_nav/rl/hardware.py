"""Where and how the learner computes: the device, the precision of its convolutions, torch's threads.

Rendering always stays on the CPU (Embree); the policy and every bonus network go to the
device. The thread policy exists because torch's OpenMP threads compete for the cores with
Embree's thread pool and with whatever else runs on the machine, and an OpenMP team with a
thread waiting for a busy core stalls at every barrier (measured on 2 cores with one busy
process beside training: a PPO update 3.5x slower on 2 threads than on 1). So:

* while the environments step, torch runs the policy on a handful of observations with
  ``rollout_threads`` (default 1: the ray cast keeps the cores);
* the learner's phases (bonus compute, PPO update, bonus update) use ``torch_threads``, by
  default the cores the process may run on minus those other processes kept busy during the
  rollout just collected (:class:`CoreMeter`; at least 1).

Measured: docs/benchmarks.md.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import TypeVar

import torch
from torch import nn

from eme_nav.errors import ConfigError
from eme_nav.rl.encoder import Convolutions

M = TypeVar("M", bound=nn.Module)
PRECISIONS = ("fp32", "bf16")
_DEVICE = re.compile(r"auto|cpu|cuda(:\d+)?")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, which containers and ``taskset`` narrow)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@dataclass(frozen=True)
class Hardware:
    """How a run uses the machine; none of it changes what is learned beyond rounding.

    Attributes:
        device: ``auto`` (CUDA when torch sees a GPU, else the CPU), ``cpu``, ``cuda``, ``cuda:N``.
        precision: ``fp32``, or ``bf16``: convolutions under autocast in bfloat16; linear heads,
            losses and optimizer state stay float32. fp32 is the default: on CPUs without native
            bfloat16 (no AMX-BF16 / AVX512-BF16) bf16 is emulated and slower (measured in
            docs/benchmarks.md), and fp32 runs reproduce across devices.
        torch_threads: torch's intra-op threads in the learner's phases; ``None`` (auto): the
            cores the process may run on less those other processes are keeping busy, measured
            over each rollout. A fixed number makes reruns bit-identical whatever the load.
        rollout_threads: torch's threads while the environments step (the policy on ``N``
            observations at a time); 1 leaves the cores to the ray caster.
    """

    device: str = "auto"
    precision: str = "fp32"
    torch_threads: int | None = None
    rollout_threads: int = 1

    def __post_init__(self) -> None:
        if not _DEVICE.fullmatch(self.device):
            raise ConfigError(f"--device {self.device!r}: use auto, cpu, cuda or cuda:N")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"--precision {self.precision!r}: use one of {', '.join(PRECISIONS)}")
        if self.torch_threads is not None and self.torch_threads < 1:
            raise ConfigError(f"--torch-threads must be >= 1, got {self.torch_threads}")
        if self.rollout_threads < 1:
            raise ConfigError(f"--rollout-threads must be >= 1, got {self.rollout_threads}")

    def torch_device(self) -> torch.device:
        """The device asked for; a clear error where it is not there."""
        return resolve_device(self.device)

    def learner_threads(self, busy_elsewhere: float = 0.0) -> int:
        """Threads for the learner's phases while other processes keep ``busy_elsewhere`` cores busy."""
        if self.torch_threads is not None:
            return self.torch_threads
        return max(1, available_cores() - round(busy_elsewhere))

    @property
    def autocast_dtype(self) -> torch.dtype | None:
        return torch.bfloat16 if self.precision == "bf16" else None

    def describe(self) -> dict:
        """What the run actually used, for logs and benchmark JSON."""
        device = self.torch_device()
        return {
            **asdict(self),
            "device": str(device),
            "device_name": device_name(device),
            "torch_threads": "auto" if self.torch_threads is None else self.torch_threads,
            "cores": available_cores(),
            "native_bf16": native_bf16(device),
        }


def resolve_device(name: str) -> torch.device:
    """``auto`` -> ``cuda`` when available, else ``cpu``; CUDA asked for where there is none is an error."""
    if not _DEVICE.fullmatch(name):
        raise ConfigError(f"--device {name!r}: use auto, cpu, cuda or cuda:N")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            build = f"built with CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
            raise ConfigError(
                f"--device {name}: torch sees no CUDA device (torch {torch.__version__}, {build}); "
                "use --device cpu, or --device auto to fall back to the CPU"
            )
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise ConfigError(
                f"--device {name}: there {'is' if count == 1 else 'are'} only {count} CUDA "
                f"device{'s' if count != 1 else ''} (cuda:0{f'..cuda:{count - 1}' if count > 1 else ''})"
            )
    return device


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    try:
        return str(torch._C._cpu._get_cpu_capability().get("cpu_name", "cpu"))
    except (AttributeError, RuntimeError):
        return "cpu"


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bfloat16 in hardware (CUDA sm80+; CPUs with AMX-BF16 or AVX512-BF16)."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    try:
        caps = torch._C._cpu._get_cpu_capability()
        return bool(caps.get("amx_bf16") or caps.get("avx512_bf16"))
    except (AttributeError, RuntimeError):
        try:
            flags = open("/proc/cpuinfo").read()
        except OSError:
            return False
        return " amx_bf16" in flags or " avx512_bf16" in flags


def cpu_seconds() -> float:
    """CPU time this process has used so far, every thread of it (user + system)."""
    t = os.times()
    return t.user + t.system


def cores_busy(cpu: float, wall: float, cores: int | None = None) -> float:
    """The share of the process's cores kept busy: ``cpu`` seconds of CPU over ``wall`` seconds on ``cores``
    cores (default: those it may run on); 1 is every core busy all the time."""
    return cpu / max(wall, 1e-9) / (cores or available_cores())


class CoreMeter:
    """How many cores other processes kept busy since the last reading.

    The machine's busy time (``/proc/stat``: user, nice, system, irq, softirq; not the
    hypervisor's steal) less this process's own CPU time, over the wall time between two
    readings. Where ``/proc/stat`` does not exist it reads 0 (the learner then takes every core).
    """

    def __init__(self) -> None:
        self._last = self._now()

    @staticmethod
    def _now() -> tuple[float, float, float] | None:
        try:
            with open("/proc/stat") as f:
                ticks = [int(v) for v in f.readline().split()[1:8]]
        except (OSError, ValueError):
            return None
        busy = (ticks[0] + ticks[1] + ticks[2] + ticks[5] + ticks[6]) / os.sysconf("SC_CLK_TCK")
        own = os.times()
        return busy, own.user + own.system, time.monotonic()

    def busy_elsewhere(self) -> float:
        """Cores kept busy by other processes since the last call (or since construction)."""
        now, last = self._now(), self._last
        self._last = now
        if now is None or last is None or now[2] - last[2] < 0.05:
            return 0.0
        return max(0.0, ((now[0] - last[0]) - (now[1] - last[1])) / (now[2] - last[2]))


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """torch's intra-op threads set to ``n`` for the block (a process-wide setting, restored after)."""
    before = torch.get_num_threads()
    if n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n != before:
            torch.set_num_threads(before)


def adam(params, lr: float, eps: float = 1e-8) -> torch.optim.Adam:
    """Adam with its fused kernel: one pass over every parameter instead of several per tensor
    (a PPO step on the 2-core machine: 1.0 ms instead of 3.5 ms; docs/benchmarks.md)."""
    return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)


def place(module: M, device: torch.device, precision: str = "fp32") -> M:
    """Put a network on ``device``, its 4-D weights channels-last, its convolutions at ``precision``.

    The one place the policy and every bonus get their device, memory format and precision.
    """
    module.to(device, memory_format=torch.channels_last)  # type: ignore[call-overload]  # torch's stubs omit memory_format
    dtype = torch.bfloat16 if precision == "bf16" else None
    for m in module.modules():
        if isinstance(m, Convolutions):
            m.autocast_dtype = dtype
    return module
