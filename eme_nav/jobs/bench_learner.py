"""``eme-nav bench learner``: the learner's kernels, each against the alternatives it was chosen over.

The choices behind the learner (channels-last layout, the precision, fused Adam, the reward
ensemble as grouped convolutions, observations decoded by one matrix product) are measured
here side by side, each group's variants taking turns in short slices (the median slice
counts), so that the ratios hold on a noisy machine. The learner's kernels run on its
learner threads, the rollout's on its rollout threads, as in training. A large matrix product
gives the machine's practical float32 peak to set the PPO minibatch's GFLOP/s against.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, stack_module_state
from torch.utils.flop_counter import FlopCounterMode

from eme_nav.bonus.eme import RewardEnsemble
from eme_nav.jobs.timing import interleaved, matmul, matmul_gflop_per_s
from eme_nav.rl.encoder import EncoderConfig, decode_observations, pack_observations
from eme_nav.rl.hardware import CoreMeter, Hardware, adam, place, torch_threads
from eme_nav.rl.policy import ActorCritic
from eme_nav.rl.ppo import PPOConfig


def _policy(
    precision: str, channels_last: bool, device: torch.device, num_actions: int, size: int, recurrent: bool = False
) -> ActorCritic:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        policy = place(ActorCritic(EncoderConfig(), size, size, num_actions, recurrent), device, precision)
    if channels_last:
        return policy
    # torch's stubs omit Module.to's memory_format
    return policy.to(memory_format=torch.contiguous_format)  # type: ignore[call-overload]


def _input(n: int, size: int, device: torch.device, channels_last: bool) -> torch.Tensor:
    x = torch.rand(n, 4, size, size, device=device)
    return x.contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format)


def _minibatch_step(policy: ActorCritic, x: torch.Tensor, sequences: int = 0) -> Callable[[], None]:
    """One minibatch's forward and backward pass; a recurrent policy reads ``x`` as ``sequences`` sequences."""
    actions = torch.zeros(len(x), dtype=torch.long, device=x.device)
    starts = torch.zeros(len(x), dtype=torch.bool, device=x.device)
    hidden = policy.initial_hidden(sequences)

    def step() -> None:
        logp, entropy, value, _ = policy.evaluate(x, hidden, starts, actions)
        (logp.mean() + value.mean() + entropy.mean()).backward()
        policy.zero_grad(set_to_none=True)

    return step


class _VmapEnsemble(nn.Module):
    """The alternative to :class:`RewardEnsemble`: K separate models stacked and run by ``torch.vmap``."""

    def __init__(self, in_channels: int, size: int, num_actions: int, k: int):
        super().__init__()
        models = [
            nn.Sequential(
                nn.Conv2d(in_channels, 8, 8, stride=4),
                nn.ReLU(),
                nn.Conv2d(8, 16, 4, stride=2),
                nn.ReLU(),
                nn.Flatten(),
                nn.LazyLinear(64),
                nn.ReLU(),
                nn.Linear(64, num_actions),
            )
            for _ in range(k)
        ]
        for m in models:
            m(torch.zeros(1, in_channels, size, size))  # materialise the lazy layer
        params, _ = stack_module_state(models)
        self.names = list(params)
        self.stacked = nn.ParameterList([nn.Parameter(params[n].detach().clone()) for n in self.names])
        self.skeleton = [copy.deepcopy(models[0]).to("meta")]  # a list: not a submodule

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        def one(params, x):
            return functional_call(self.skeleton[0], dict(zip(self.names, params)), (x,))

        return torch.vmap(one, in_dims=(0, None))(tuple(self.stacked), x).transpose(0, 1)


def _ensemble_rollout_work(ensemble: nn.Module, x: torch.Tensor, minibatch: int = 128) -> Callable[[], None]:
    """One rollout's ensemble work in EME: a no-grad pass over every state, then one epoch of training steps."""
    optimizer = adam(ensemble.parameters(), lr=1e-4)

    def work() -> None:
        with torch.no_grad():
            for k in range(0, len(x), 512):
                ensemble(x[k : k + 512])
        for k in range(0, len(x), minibatch):
            loss = ensemble(x[k : k + minibatch]).square().mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

    return work


_Runs = dict[str, Callable[[], None]]  # variant -> one call of its work
_LAYOUTS = (  # (variant, precision, channels-last)
    ("fp32 NCHW", "fp32", False),
    ("fp32 channels-last", "fp32", True),
    ("bf16 channels-last", "bf16", True),
)


def _layout_minibatch_steps(device: torch.device, actions: int, size: int, minibatch: int) -> _Runs:
    """A PPO minibatch's forward and backward pass under each memory layout and precision."""
    return {
        label: _minibatch_step(_policy(precision, cl, device, actions, size), _input(minibatch, size, device, cl))
        for label, precision, cl in _LAYOUTS
    }


def _recurrent_minibatch_steps(
    feed_forward: Callable[[], None], device: torch.device, actions: int, size: int, minibatch: int, length: int
) -> _Runs:
    """The feed-forward policy's minibatch step beside the GRU policy's, reading as many observations as
    sequences of ``length`` steps."""
    recurrent = _policy("fp32", True, device, actions, size, recurrent=True)
    return {
        "SimpleCNN (feed-forward)": feed_forward,
        "SimpleCNN + GRU 512": _minibatch_step(recurrent, _input(minibatch, size, device, True), minibatch // length),
    }


def _rollout_step(policy: ActorCritic, x: torch.Tensor) -> Callable[[], None]:
    """One rollout step: the policy samples an action for every observation of ``x`` from a fresh hidden state."""
    generator = torch.Generator().manual_seed(0)
    start = torch.zeros(len(x), dtype=torch.bool)

    def step() -> None:
        policy.act(x, policy.initial_hidden(len(x)), start, generator)

    return step


def _layout_rollout_steps(device: torch.device, actions: int, size: int, envs: int) -> _Runs:
    """A rollout's policy step under each memory layout and precision."""
    steps = {}
    for label, precision, cl in _LAYOUTS:
        policy, x = _policy(precision, cl, device, actions, size), _input(envs, size, device, cl)
        steps[label] = _rollout_step(policy, x)
    return steps


def _adam_steps(device: torch.device, actions: int, size: int) -> _Runs:
    """torch's default Adam beside the fused one, stepping the policy's parameters with random gradients."""
    params = list(_policy("fp32", True, device, actions, size).parameters())
    for p in params:
        p.grad = torch.randn_like(p)
    adams = {"per-tensor (torch default)": torch.optim.Adam(params, lr=1e-5), "fused": adam(params, lr=1e-5)}
    return {k: o.step for k, o in adams.items()}


def _ensemble_rollouts(device: torch.device, actions: int, size: int, rollout: int) -> _Runs:
    """One rollout's work of the shipped reward ensemble beside the same six models run by ``torch.vmap``."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        grouped = place(RewardEnsemble(4, size, size, actions, 6), device)
        vmapped = _VmapEnsemble(4, size, actions, 6).to(device)
    x = _input(rollout, size, device, True)
    return {
        "grouped convolutions (shipped)": _ensemble_rollout_work(grouped, x),
        "torch.vmap over 6 models": _ensemble_rollout_work(vmapped, x),
    }


def _observation_decode(device: torch.device, size: int, envs: int) -> _Runs:
    """Random RGB-D observations packed to uint8 and decoded to the network's input."""
    rng = np.random.default_rng(0)
    obs: dict[str, np.ndarray] = {
        "rgb": rng.integers(0, 256, (envs, size, size, 3), dtype=np.uint8),
        "depth": rng.uniform(0, 10, (envs, size, size, 1)).astype(np.float32),
    }
    enc = EncoderConfig()

    def decode() -> None:
        decode_observations(pack_observations(obs, enc).to(device), enc)

    return {"pack to uint8, then decode": decode}


def _matmul(device: torch.device) -> _Runs:
    """A large float32 matrix product: the machine's practical peak."""
    return {"matmul": matmul(device)}


def _measure(threads: int, runs: _Runs, seconds: float) -> dict[str, Any]:
    """Milliseconds per call of each variant on ``threads`` threads, and its speed against the first."""
    with torch_threads(threads):
        rates = interleaved(runs, seconds * len(runs))
    first = next(iter(rates.values()))
    return {
        "threads": threads,
        "variants": {
            name: {"ms": round(1000 / rate, 3), "speed_vs_first": round(rate / first, 3)}
            for name, rate in rates.items()
        },
    }


def bench_learner(
    resolution: int = 64,
    envs: int = 8,
    minibatch: int = 64,
    rollout: int = 1024,
    seconds: float = 2.0,
    hardware: Hardware = Hardware(),
) -> dict:
    """Milliseconds per call of every variant in every group, and each variant's ratio to the group's first."""
    device, size, actions = hardware.torch_device(), resolution, 3
    meter = CoreMeter()
    time.sleep(0.5)
    learner_threads = hardware.learner_threads(meter.busy_elsewhere())  # as training would choose now
    rollout_threads = hardware.rollout_threads
    length = PPOConfig().sequence_length
    ppo = _layout_minibatch_steps(device, actions, size, minibatch)
    groups: dict[str, tuple[int, _Runs]] = {
        f"PPO minibatch forward + backward ({minibatch} observations)": (learner_threads, ppo),
        f"PPO minibatch forward + backward, the policy with and without its GRU ({minibatch // length} sequences x "
        f"{length} steps)": (
            learner_threads,
            _recurrent_minibatch_steps(ppo["fp32 channels-last"], device, actions, size, minibatch, length),
        ),
        f"rollout policy step ({envs} observations, no gradient)": (
            rollout_threads,
            _layout_rollout_steps(device, actions, size, envs),
        ),
        "Adam step over the policy's parameters": (learner_threads, _adam_steps(device, actions, size)),
        f"EME reward ensemble, one rollout ({rollout} states: a pass, then an epoch of 128-state steps)": (
            learner_threads,
            _ensemble_rollouts(device, actions, size, rollout),
        ),
        f"observations to network input ({envs} observations)": (
            rollout_threads,
            _observation_decode(device, size, envs),
        ),
        "2048 x 2048 float32 matrix product (the machine's practical peak)": (learner_threads, _matmul(device)),
    }
    measured = {title: _measure(threads, runs, seconds) for title, (threads, runs) in groups.items()}
    result: dict[str, Any] = {
        "device": str(device),
        "resolution": size,
        "learner_threads": learner_threads,
        "rollout_threads": rollout_threads,
        "groups": measured,
    }
    flops = _minibatch_flops(device, actions, size, minibatch)
    for v in measured[next(iter(groups))]["variants"].values():
        v["gflop_per_s"] = round(flops / 1e9 / (v["ms"] / 1000), 1)
    product = measured[list(groups)[-1]]["variants"]["matmul"]
    product["gflop_per_s"] = matmul_gflop_per_s(1000 / product["ms"])
    result["table"] = _table(result)
    return result


def _minibatch_flops(device: torch.device, actions: int, size: int, minibatch: int) -> float:
    policy = _policy("fp32", True, device, actions, size)
    with FlopCounterMode(display=False) as counter:
        _minibatch_step(policy, _input(minibatch, size, device, True))()
    return float(counter.get_total_flops())


def _table(r: dict) -> str:
    lines = [
        f"device {r['device']}, {r['resolution']}x{r['resolution']} RGB-D; learner threads {r['learner_threads']}, "
        f"rollout threads {r['rollout_threads']}",
        "",
        "| what | variant | threads | ms per call | speed vs first | GFLOP/s |",
        "|---|---|---|---|---|---|",
    ]
    for title, g in r["groups"].items():
        for k, (name, v) in enumerate(g["variants"].items()):
            gflops = f"{v['gflop_per_s']:.1f}" if "gflop_per_s" in v else ""
            lines.append(
                f"| {title if k == 0 else ''} | {name} | {g['threads']} | {v['ms']:.2f} | "
                f"{v['speed_vs_first']:.2f}x | {gflops} |"
            )
    return "\n".join(lines)
