"""``eme-nav bench train``: training steps/s of the environment alone, PPO and PPO + each bonus, side by side.

Every variant (a bonus under a device, precision and thread setting) is a real training run;
its seconds per update come from the run's own phase timings. Rounds interleave the variants,
so that a burst of load on a shared machine hits each of them, and ``background_load`` busy
processes can run beside the measurement, to see a thread policy under load as well as idle.
"""

from __future__ import annotations

import multiprocessing
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from eme_nav.env.core import action_space
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.jobs.timing import fp32_peak_gflop_per_s
from eme_nav.rl.hardware import Hardware, available_cores
from eme_nav.rl.storage import channels_last_zeros
from eme_nav.training.config import TrainConfig
from eme_nav.training.run_folder import read_metrics
from eme_nav.training.train import build_policy, encoder_config, train

PHASES = {  # metrics column -> name in the report
    "time_rollout_env_s": "rollout_env",
    "time_rollout_policy_s": "rollout_policy",
    "time_bonus_compute_s": "bonus_compute",
    "time_ppo_s": "ppo_update",
    "time_bonus_update_s": "bonus_update",
}
LEARNER_PHASES = ("rollout_policy", "bonus_compute", "ppo_update", "bonus_update")
CORES = ("cores_busy", "cores_busy_rollout", "cores_busy_learn")  # metrics columns: the share of the cores busy


@dataclass(frozen=True)
class Variant:
    """One measured configuration: a bonus under a hardware setting, its rollouts in turn with the updates or
    (``overlap``) beside them."""

    bonus: str
    hardware: Hardware
    overlap: bool = False
    task: str = "explore"  # a goal task trains with its dense reward

    def name(self, several_settings: bool) -> str:
        name = self.bonus + ("+overlap" if self.overlap else "") + ("" if self.task == "explore" else f"@{self.task}")
        if not several_settings:
            return name
        h = self.hardware
        return f"{name}@{h.precision},r{h.rollout_threads}/u{h.torch_threads or 'auto'}"


def ppo_update_flops(config: TrainConfig, num_actions: int) -> float:
    """Floating-point operations of one PPO update of ``config`` (every epoch's forward and
    backward passes over the whole rollout), counted by torch on one minibatch and scaled."""
    from torch.utils.flop_counter import FlopCounterMode

    ppo = config.ppo
    size = config.env.num_envs * ppo.num_steps // ppo.num_minibatches
    policy = build_policy(config, num_actions)
    x = channels_last_zeros(size, shape=(encoder_config(config).channels, config.env.resolution, config.env.resolution))
    goal = torch.zeros(size, policy.goal_size) if policy.goal_size else None  # a goal task's policy sees its goal
    with FlopCounterMode(display=False) as counter:
        logits, value, _ = policy(x, policy.initial_hidden(size), torch.zeros(size, dtype=torch.bool), goal)
        (logits.logsumexp(-1).mean() + value.mean()).backward()
    return float(counter.get_total_flops()) * ppo.epochs * ppo.num_minibatches


def _spin() -> None:  # a busy core, as a test suite or another job beside training would be
    while True:
        pass


@contextmanager
def _busy_processes(count: int) -> Iterator[None]:
    """``count`` busy processes running beside the block, terminated when it ends."""
    spinners = [multiprocessing.get_context("spawn").Process(target=_spin, daemon=True) for _ in range(count)]
    for p in spinners:
        p.start()
    try:
        yield
    finally:
        for p in spinners:
            p.terminate()


def _hardware_settings(
    hardware: Hardware, precisions: tuple[str, ...] | None, thread_policies: tuple[tuple[int, int | None], ...] | None
) -> list[Hardware]:
    """``hardware`` under every precision and every (rollout threads, learner threads) pair; both default to its own."""
    return [
        replace(hardware, precision=p, rollout_threads=r, torch_threads=u)
        for p in (precisions or (hardware.precision,))
        for r, u in (thread_policies or ((hardware.rollout_threads, hardware.torch_threads),))
    ]


def _env_seconds(vec: ExploreVectorEnv, actions: np.ndarray) -> float:
    """Seconds the environment alone takes to step through ``actions``."""
    start = time.perf_counter()
    for a in actions:
        vec.step(a)
    return time.perf_counter() - start


def on_task(config: TrainConfig, task: str) -> TrainConfig:
    """``config`` on ``task``: a goal task trains with its dense reward."""
    goal = task != "explore"
    return replace(config, env=replace(config.env, task=task, reward="dense" if goal else config.env.reward))


def _timed_updates(config: TrainConfig, variant: Variant, total_steps: int) -> list[dict]:
    """The metrics rows of a ``total_steps``-step training run of ``variant``, less the first update (a warm-up)."""
    with tempfile.TemporaryDirectory() as tmp:
        cfg = replace(
            on_task(config, variant.task),
            bonus=replace(config.bonus, name=variant.bonus),
            run=replace(config.run, total_steps=total_steps, overlap=variant.overlap),
        )
        train(cfg, tmp, progress=False, hardware=variant.hardware)
        return read_metrics(tmp)[1:]


def _time_rounds(
    vec: ExploreVectorEnv,
    actions: np.ndarray,
    config: TrainConfig,
    variants: list[tuple[str, Variant]],
    rounds: int,
    run_steps: int,
) -> tuple[float, dict[str, dict[str, float]], dict[str, list[int]], dict[str, dict[str, float]]]:
    """Seconds summed over ``rounds`` rounds: of the environment alone stepping through ``actions``, and of each
    named variant's phases in the timed updates of a ``run_steps``-step run; with the learner threads each of
    those updates used and the mean share of the cores they kept busy."""
    env_seconds = 0.0
    phase_seconds = {name: dict.fromkeys([*PHASES.values(), "update"], 0.0) for name, _ in variants}
    threads_used: dict[str, list[int]] = {name: [] for name, _ in variants}
    busy: dict[str, dict[str, list[float]]] = {name: {k: [] for k in CORES} for name, _ in variants}
    for _ in range(rounds):  # as many steps as a run's timed updates, episode resets included
        env_seconds += _env_seconds(vec, actions)
        for name, variant in variants:
            for row in _timed_updates(config, variant, run_steps):
                for column, phase in PHASES.items():
                    phase_seconds[name][phase] += float(row[column])
                phase_seconds[name]["update"] += float(row["time_update_s"])
                threads_used[name].append(int(row["torch_threads"]))
                for k in CORES:
                    busy[name][k].append(float(row[k]))
    # NaN where a variant's rollout and learning shared the time (--overlap): only the whole update's share is known
    cores = {name: {k: round(float(np.mean(v)), 3) for k, v in b.items()} for name, b in busy.items()}
    return env_seconds, phase_seconds, threads_used, cores


def _variant_row(
    variant: Variant,
    name: str,
    seconds: dict[str, float],
    threads_used: list[int],
    per_update: int,
    env_per_update: float,
    flops: float,
    peak: float,
    cores: dict[str, float],
) -> dict[str, Any]:
    """A variant's report from its mean seconds per update in each phase."""
    total = seconds.pop("update")  # the update's wall time: with --overlap less than its phases' sum
    learner = sum(seconds[k] for k in LEARNER_PHASES)
    return {
        "name": name,
        "bonus": variant.bonus,
        "overlap": variant.overlap,
        "task": variant.task,
        "hardware": variant.hardware.describe(),
        "learner_threads_used": round(float(np.mean(threads_used)), 2),
        "sps": round(per_update / total, 1),
        "x_env_only": round(env_per_update / total, 3),
        "seconds_per_update": {k: round(v, 4) for k, v in seconds.items()},
        "seconds_per_update_total": round(total, 4),
        "learner_share": round(learner / total, 3),
        "ppo_update_gflop_per_s": round(flops / 1e9 / seconds["ppo_update"], 1),
        "ppo_update_x_peak": round(flops / 1e9 / seconds["ppo_update"] / peak, 3),
        **cores,
    }


def _add_cost_vs_ppo(rows: list[dict[str, Any]], variants: list[Variant]) -> None:
    """Each row's seconds per update against plain PPO's under the same hardware setting, overlap and task (None
    without one); a goal task's row also against plain PPO exploring (``cost_vs_explore``: a task step's cost)."""

    def ppo(v: Variant, task: str) -> dict[str, Any] | None:
        same = (q for q, w in zip(rows, variants) if w == Variant("none", v.hardware, v.overlap, task))
        return next(same, None)

    def ratio(r: dict[str, Any], base: dict[str, Any] | None) -> float | None:
        return round(r["seconds_per_update_total"] / base["seconds_per_update_total"], 3) if base else None

    for r, v in zip(rows, variants):
        r["cost_vs_ppo"] = ratio(r, ppo(v, v.task))
        if v.task != "explore":
            r["cost_vs_explore"] = ratio(r, ppo(v, "explore"))


def bench_train(
    config: TrainConfig = TrainConfig(),
    updates: int = 3,
    rounds: int = 2,
    bonuses: tuple[str, ...] = ("none", "eme"),
    hardware: Hardware = Hardware(),
    precisions: tuple[str, ...] | None = None,
    thread_policies: tuple[tuple[int, int | None], ...] | None = None,
    background_load: int = 0,
    with_overlap: bool = False,
    tasks: tuple[str, ...] = (),
    peak_seconds: float = 2.0,
) -> dict:
    """Steps/s and seconds per phase of every variant of the training ``config`` (its scenes,
    envs, resolution, policy and PPO settings), with the environment alone as the yardstick.

    Variants are every bonus under every precision in ``precisions`` and every ``(rollout
    threads, learner threads)`` pair in ``thread_policies`` (both default to ``hardware``'s;
    learner threads ``None``: the automatic choice), each also with ``--overlap`` when
    ``with_overlap``. A variant's learner threads are reported as the mean count its updates
    used; its seconds per update are the updates' wall time (rollout and learning, which
    ``--overlap`` runs side by side), beside each phase's own seconds. Each goal task of ``tasks`` adds plain PPO
    on it (dense reward, the goal observation, STOP) beside plain PPO exploring: what a task step costs in
    training. The machine's fp32 peak is measured for ``peak_seconds`` before the variants and again after them.
    """
    scenes, envs, seed = config.env.scenes, config.env.num_envs, config.run.seed
    settings = _hardware_settings(hardware, precisions, thread_policies)
    overlaps = (False, True) if with_overlap else (False,)
    variants = [Variant(b, h, o) for h in settings for o in overlaps for b in bonuses]
    variants += [Variant("none", h, o, task) for task in tasks for h in settings for o in overlaps]
    if tasks and not any(v.bonus == "none" and v.task == "explore" for v in variants):
        raise ValueError("a task's step cost is measured against plain PPO exploring: keep none in the bonuses")
    names = [v.name(len(settings) > 1) for v in variants]
    per_update = envs * config.ppo.num_steps
    vec = ExploreVectorEnv(envs, scenes, config.env_config(), data_root=config.env.data_root)
    vec.core.preload()  # as training does
    vec.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, 3, (updates * per_update // envs, envs))
    named = list(zip(names, variants))
    run_steps = (updates + 1) * per_update  # the first update warms up
    with _busy_processes(background_load):
        # the peak on the learner's threads when idle, under the same load, before and after the variants (the higher)
        threads = hardware.learner_threads()
        peak_before = fp32_peak_gflop_per_s(hardware.torch_device(), threads, peak_seconds)
        env_seconds, phase_seconds, threads_used, cores = _time_rounds(vec, actions, config, named, rounds, run_steps)
        peak = max(peak_before, fp32_peak_gflop_per_s(hardware.torch_device(), threads, peak_seconds))
    timed_updates = rounds * updates
    env_per_update = env_seconds / timed_updates
    flops_of = {}  # per task: a goal task's policy has the goal's embedding and STOP
    for task in dict.fromkeys(v.task for v in variants):
        task_config = on_task(config, task)
        space = action_space(task_config.env_config())
        assert isinstance(space, spaces.Discrete)
        flops_of[task] = ppo_update_flops(task_config, int(space.n))
    flops = flops_of["explore"] if "explore" in flops_of else next(iter(flops_of.values()))
    seconds = {name: {k: v / timed_updates for k, v in phase_seconds[name].items()} for name in names}
    rows_out = [
        _variant_row(v, n, seconds[n], threads_used[n], per_update, env_per_update, flops_of[v.task], peak, cores[n])
        for n, v in named
    ]
    _add_cost_vs_ppo(rows_out, variants)  # each variant against plain PPO under the same setting
    result = {
        "scenes": scenes,
        "envs": envs,
        "resolution": config.env.resolution,
        "policy": "SimpleCNN + GRU" if config.policy.recurrent else "SimpleCNN (feed-forward)",
        "rollout_steps": config.ppo.num_steps,
        "updates_per_round": updates,
        "rounds": rounds,
        "background_load": background_load,
        "overlap_measured": with_overlap,
        "cores": available_cores(),
        "torch": torch.__version__,
        "env_only": {"sps": round(per_update / env_per_update, 1), "seconds_per_update": round(env_per_update, 4)},
        "ppo_update_gflop": round(flops / 1e9, 2),
        "fp32_peak_gflop_per_s": peak,
        "variants": rows_out,
        "sps": {"env_only": round(per_update / env_per_update, 1), **{r["name"]: r["sps"] for r in rows_out}},
    }
    result["table"] = _table(result)
    return result


def _share(value: float) -> str:
    return "—" if value != value else f"{value:.0%}"  # NaN: not measured apart (--overlap)


def _table(r: dict) -> str:
    first = r["variants"][0]["hardware"]
    lines = [
        f"{r['envs']} envs, {r['resolution']}x{r['resolution']} RGB-D, {r['policy']}, scenes {r['scenes']}, "
        f"{r['rounds']} "
        f"round{'s' if r['rounds'] > 1 else ''} x {r['updates_per_round']} "
        f"update{'s' if r['updates_per_round'] > 1 else ''}; device {first['device']} ({first['device_name']}), "
        f"{r['cores']} cores, "
        f"torch {r['torch']}"
        + (
            f"; {r['background_load']} busy process{'es' if r['background_load'] > 1 else ''} beside it"
            if r["background_load"]
            else ""
        ),
        "| variant | precision | threads: rollout/learner (used) | steps/s | x env-only | cost vs PPO | rollout env s "
        "| rollout policy s | bonus compute s | PPO update s | bonus update s | PPO GFLOP/s (x peak) | learner share "
        "| cores busy: rollout / learning / all |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        f"| env only (random actions) | | | {r['env_only']['sps']:.0f} | 1.00 | "
        f"| {r['env_only']['seconds_per_update']:.3f} | | | | | | | |",
    ]
    for v in r["variants"]:
        s, h = v["seconds_per_update"], v["hardware"]
        label = ("PPO" if v["bonus"] == "none" else f"PPO + {v['bonus']}") + (", overlap" if v["overlap"] else "")
        label += f" on {v['task']}" if v.get("task", "explore") != "explore" else ""
        explore = v.get("cost_vs_explore")
        cost = f"{explore:.2f}x PPO exploring" if explore else f"{v['cost_vs_ppo']:.2f}x" if v["cost_vs_ppo"] else "—"
        lines.append(
            f"| {label} | {h['precision']} | {h['rollout_threads']}/{h['torch_threads']} "
            f"({v['learner_threads_used']:g}) | {v['sps']:.0f} | "
            f"{v['x_env_only']:.2f} | {cost} | {s['rollout_env']:.3f} | {s['rollout_policy']:.3f} | "
            f"{s['bonus_compute']:.3f} | {s['ppo_update']:.3f} | {s['bonus_update']:.3f} | "
            f"{v['ppo_update_gflop_per_s']:.1f} ({v['ppo_update_x_peak']:.2f}x) | {v['learner_share']:.0%} | "
            f"{_share(v['cores_busy_rollout'])} / {_share(v['cores_busy_learn'])} / {_share(v['cores_busy'])} |"
        )
    lines.append(
        f"(seconds per {r['envs'] * r['rollout_steps']:,}-step update; the PPO update is "
        f"{r['ppo_update_gflop']} GFLOP, counted by torch's FlopCounterMode; the machine's float32 peak, a "
        f"2048 x 2048 matrix product measured in the same run, {r['fp32_peak_gflop_per_s']:.0f} GFLOP/s)"
    )
    return "\n".join(lines)
