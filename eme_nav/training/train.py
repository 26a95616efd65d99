"""PPO + exploration bonus over the batched environment, CleanRL-style: :func:`_train` reads top to bottom.

Per update: roll out ``num_steps`` x ``num_envs``; compute the bonus of every transition;
normalise it; add it (and, where an episode was truncated, ``gamma * V(terminal obs)``) to the
extrinsic reward; GAE; PPO epochs; train the bonus. The bonus is computed *before* returns and
advantages, so it reaches the policy gradient (computed after them, it would be logged but never
learned from).

The networks live on ``Hardware.device``; the environments render on the CPU and their
observations cross packed as uint8. The rollout runs torch on ``rollout_threads`` so the ray
caster keeps the cores, the learner's phases on ``torch_threads`` (:mod:`eme_nav.rl.hardware`).
Run-folder I/O is :mod:`eme_nav.training.run_folder`; the ranks of a distributed run are the
:class:`~eme_nav.rl.distributed.Group`, whose collectives are the identity in one process.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from tqdm import tqdm

from eme_nav.bonus.base import Bonus
from eme_nav.bonus.registry import BonusSpec, make_bonus
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError, DistributedError, EmeNavError, TrainingInterrupted
from eme_nav.rl.distributed import Group, RolloutTracker, join, rank_device, split_for_rank, stopped_by_launcher
from eme_nav.rl.encoder import EncoderConfig, goal_size
from eme_nav.rl.hardware import CoreMeter, Hardware, adam, cores_busy, cpu_seconds, place, torch_threads
from eme_nav.rl.normalize import RewardNormalizer
from eme_nav.rl.policy import ActorCritic
from eme_nav.rl.ppo import PPOBatch, PPOConfig, compute_gae, minibatch_floor, ppo_update
from eme_nav.rl.storage import RolloutStorage
from eme_nav.scene.catalog import list_scenes
from eme_nav.sim.agent import ACTIONS
from eme_nav.training.config import TrainConfig, changed_settings
from eme_nav.training.rollout import Rollout, Rollouts
from eme_nav.training.run_folder import (
    CHECKPOINT,
    DiskSpaceError,
    MetricsLog,
    RunLock,
    bulky_checkpoint,
    check_free_space,
    checkpoint_bytes,
    estimate_run_bytes,
    kept_checkpoint,
    load_checkpoint,
    parameter_digest,
    prepare_run_folder,
    replay_bytes,
    save_atomic,
    write_json_atomic,
)

RANK_SEED = 104_729  # rank r's environments, action draws and bonus sampling use seed + r * RANK_SEED


def encoder_config(config: TrainConfig) -> EncoderConfig:
    return EncoderConfig(semantic=config.env.semantic)


def bonus_spec(config: TrainConfig, num_actions: int, num_envs: int | None = None) -> BonusSpec:
    """What the run's bonus is built from (``num_envs`` defaults to the run's)."""
    res = config.env.resolution
    envs = config.env.num_envs if num_envs is None else num_envs
    options = tuple(sorted(config.bonus.options.items()))
    return BonusSpec(encoder_config(config).channels, res, res, num_actions, envs, seed=config.run.seed + 1,
                     options=options)  # fmt: skip


def build_policy(config: TrainConfig, num_actions: int) -> ActorCritic:
    """The run's policy, initialised from its seed (on the CPU, in float32; :func:`place` moves it)."""
    with torch.random.fork_rng(devices=[]), torch_threads(1):  # orthogonal init's QR rounds by thread count
        torch.manual_seed(config.run.seed)
        res = config.env.resolution
        return ActorCritic(encoder_config(config), res, res, num_actions, config.policy.recurrent,
                           goal_size(config.env.task))  # fmt: skip


def turn_vs_forward(bonus: torch.Tensor, actions: torch.Tensor) -> float:
    """The mean raw bonus of turns over that of all forward attempts pooled (nan when either is missing), as
    runs have logged it from the start; :func:`bonus_by_move` splits the forward attempts by outcome."""
    b, a = bonus.reshape(-1).float().cpu(), actions.reshape(-1).cpu()
    turn = (a == ACTIONS["turn_left"]) | (a == ACTIONS["turn_right"])
    forward = a == ACTIONS["move_forward"]
    if not turn.any() or not forward.any() or b[forward].mean() == 0:
        return float("nan")
    return (b[turn].mean() / b[forward].mean()).item()


MOVES = ("turn", "forward_free", "forward_partial", "forward_blocked")


def move_kinds(actions: torch.Tensor, poses: torch.Tensor, next_poses: torch.Tensor, step: float) -> dict:
    """Each transition's kind (boolean masks, flattened): a turn, or a forward attempt that moved the full
    ``step``, part of it (shortened or slid along a wall), or nothing (blocked); read from the poses."""
    a = actions.reshape(-1).cpu()
    moved = (next_poses[..., :2] - poses[..., :2]).reshape(-1, 2).norm(dim=1)
    forward = a == ACTIONS["move_forward"]
    return {
        "turn": (a == ACTIONS["turn_left"]) | (a == ACTIONS["turn_right"]),
        "forward_free": forward & (moved >= 0.99 * step),
        "forward_partial": forward & (moved > 0.01 * step) & (moved < 0.99 * step),
        "forward_blocked": forward & (moved <= 0.01 * step),
    }


def bonus_by_move(bonus: torch.Tensor, kinds: dict) -> dict[str, float]:
    """The mean raw bonus of each kind of move (nan where there is none), and the share of forward attempts
    that moved the full step: what a bonus pays for spinning against walking, with a blocked step (which
    pays nothing to a novelty bonus) kept apart from a free one."""
    b = bonus.reshape(-1).float().cpu()
    out = {f"bonus_{k}": round(b[m].mean().item(), 6) if m.any() else math.nan for k, m in kinds.items()}
    forward = int(sum(kinds[k].sum() for k in MOVES[1:]))
    out["forward_free_share"] = round(int(kinds["forward_free"].sum()) / forward, 4) if forward else math.nan
    return out


def synchronize(device: torch.device) -> None:
    """Wait for the device's queued work, so that a phase's wall time is its own."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def advantages_and_returns(
    storage: RolloutStorage, bonus: torch.Tensor, last_value: torch.Tensor, ppo: PPOConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE on ``extrinsic + bonus`` rewards, bootstrapping truncated episodes from ``V(terminal obs)``.

    The bonus enters here, before the advantages, so it reaches the policy gradient. The
    recursion runs on the CPU (``T x N`` numbers); the results go where ``bonus`` was.
    """
    rewards = storage.rewards + bonus.cpu() + ppo.gamma * storage.bootstrap * storage.truncated
    adv, ret = compute_gae(rewards, storage.values, storage.dones, last_value.cpu(), ppo.gamma, ppo.gae_lambda)
    return adv.to(bonus.device), ret.to(bonus.device)


class StopOnInterrupt:
    """While active, the first Ctrl-C only asks to stop (``requested``) so the update in progress can
    finish and be checkpointed; a second one interrupts at once. Only in the main thread (where
    Python delivers signals); elsewhere it does nothing."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None  # the SIGINT handler this one replaced

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        tqdm.write("Ctrl-C: finishing this update, then writing a checkpoint (Ctrl-C again stops at once)")

    def __enter__(self) -> StopOnInterrupt:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


@dataclass
class Learner:
    """Everything a run trains or keeps between updates, on this rank."""

    policy: ActorCritic
    optimizer: torch.optim.Optimizer
    bonus: Bonus
    normalizer: RewardNormalizer
    generator: torch.Generator
    num_actions: int

    def state(self) -> dict:
        """This rank's own state (the policy and optimizer are every rank's)."""
        return {
            "bonus": self.bonus.state_dict(),
            "normalizer": self.normalizer.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load(self, shared: dict, own: dict) -> None:
        self.policy.load_state_dict(shared["policy"])
        self.optimizer.load_state_dict(shared["optimizer"])
        self.bonus.load_state_dict(own["bonus"])
        self.normalizer.load_state_dict(own["normalizer"])
        self.generator.set_state(own["generator"])


def train(
    config: TrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    hardware: Hardware = Hardware(),
    overwrite: bool = False,
) -> Path:
    """Train and return the final checkpoint path. ``resume`` continues from ``out/ckpt.pt``
    (on any device: ``hardware`` is how this process computes, not part of the run's identity),
    with the same settings or a larger ``run.total_steps`` (the run extended; PPO's clip decay is
    spread over the new length). A folder that already holds a run is refused unless ``resume``
    or ``overwrite`` (which deletes the old run's files first); a folder another process is
    writing is refused either way.

    Under ``torchrun`` this process is one rank of a DD-PPO run (:mod:`eme_nav.rl.distributed`):
    it steps its own ``num_envs`` environments on its share of the scenes, gradients and running
    statistics are all-reduced, and rank 0 alone writes config, metrics and checkpoints.

    Ctrl-C (SIGINT) finishes the update in progress, writes a checkpoint and raises
    :class:`TrainingInterrupted`, which names the command that resumes; a second Ctrl-C stops at once."""
    out = Path(out)
    device = rank_device(hardware.torch_device())
    group = join(device)
    try:
        with stopped_by_launcher(group):
            config = replace(config, distributed=replace(config.distributed, ranks=group.world_size))
            return _train(config, out, resume, progress, hardware, overwrite, device, group)
    finally:
        group.close()


def _train(
    config: TrainConfig,
    out: Path,
    resume: bool,
    progress: bool,
    hardware: Hardware,
    overwrite: bool,
    device: torch.device,
    group: Group,
) -> Path:
    ppo = config.ppo
    lock = RunLock(out)  # rank 0 writes the run folder and holds it while it does
    try:
        state = _open_run(config, out, resume, overwrite, hardware, group, lock)
        envs, learner, start_update, global_step = _build(config, out, state, hardware, device, group)
        _check_space(config, out, learner, start_update, state is not None, group)
        seed = config.run.seed + 7919 * start_update + RANK_SEED * group.rank
        rollout = Rollout(envs, encoder_config(config), seed, hidden=learner.policy.initial_hidden(config.env.num_envs))
        rollouts = _rollouts(config, rollout, learner, seed, hardware, device)
        tracker = _tracker(config, group)
        log = MetricsLog(out, start_update if state is not None else None) if group.is_main else None
        per_update = config.distributed.ranks * config.env.num_envs * ppo.num_steps
        desc = f"train {config.bonus.name}" + (f" ({config.distributed.ranks} ranks)" if group.distributed else "")
        bar = tqdm(total=config.num_updates * per_update, initial=global_step, unit="step", desc=desc,
                   disable=not progress or not group.is_main)  # fmt: skip
        t0, steps0, done = time.perf_counter(), global_step, start_update
        meter = CoreMeter()
        try:
            with StopOnInterrupt() as stop:
                for update in range(start_update, config.num_updates):
                    t_iter, cpu_iter = time.perf_counter(), cpu_seconds()
                    # 1. roll out with the current policy (with --overlap: the rollout made beside the last update)
                    meter.busy_elsewhere()  # from here: what else ran during the rollout
                    filled, finished, info, last_value, rolled = rollouts.take(
                        stop=lambda steps: tracker.should_stop(update, steps)
                    )
                    tracker.finished(update)
                    busy = meter.busy_elsewhere()
                    group.take_reduce_seconds()
                    if update + 1 < config.num_updates and not stop.requested:
                        rollouts.start_next(learner.policy)  # with --overlap: the next rollout, beside this update
                    cpu_learn = cpu_seconds()
                    # 2. bonus -> normalise -> GAE -> PPO -> train the bonus
                    learned = _learn(config, learner, filled, last_value, update, group, device,
                                     threads=lambda: _learner_threads(busy, rollouts, hardware))  # fmt: skip
                    times = learned["times"]
                    times.pop("start")
                    times.update(rolled, wall_s=times["end"] - t_iter, cpu_s=cpu_seconds() - cpu_iter)
                    if not rollouts.beside:  # learning alone: its CPU time is its own
                        times["cpu_learn_s"] = cpu_seconds() - cpu_learn
                    # 3. what every rank saw, on rank 0: finished episodes, the bonus, Ctrl-C (any rank's stops all)
                    seen = group.gather({"finished": finished, "coverage_now": float(np.mean(info["coverage"])),
                                         "bonus_raw_mean": learned["raw_bonus"].mean().item(),
                                         "stop": stop.requested, "steps": filled.num_steps})  # fmt: skip
                    tracker.forget(update)  # every rank is past this update's rollout
                    collected = sum(rank["steps"] for rank in seen) * config.env.num_envs
                    global_step += collected
                    bar.update(collected)
                    sps = (global_step - steps0) / (times["end"] - t0)
                    row = _metrics_row(config, update, global_step, sps, seen, filled, learned, group, tracker)
                    if log is not None:
                        log.log(row)
                    bar.set_postfix(sps=f"{sps:.0f}", cov=f"{row['coverage_now']:.2f}")
                    # 4. checkpoint
                    stop_now = any(rank["stop"] for rank in seen)
                    keep = update + 1 in config.run.keep_checkpoints
                    last = update + 1 == config.num_updates
                    if (update + 1) % config.run.checkpoint_every == 0 or last or keep or stop_now:
                        _checkpoint(config, out, update + 1, global_step, learner, group, keep)
                    done = update + 1
                    if stop_now:
                        break
        finally:
            rollouts.abandon()  # stopped or failed with a rollout in flight: it is not learned from
        bar.close()
        if log is not None:
            log.close()
    finally:
        lock.release()
    if done < config.num_updates:
        raise TrainingInterrupted(
            f"interrupted after update {done} of {config.num_updates}: checkpoint written to "
            f"{out / CHECKPOINT}; continue with the same command and --resume"
        )
    return out / CHECKPOINT


def _learner_threads(busy: float, rollouts: Rollouts, hardware: Hardware) -> int:
    """The learner's threads for its next phase: a rollout still running beside it keeps its threads' cores
    busy too (an OpenMP team that waits for a busy core stalls at every barrier); asked again before each
    phase, so the phases after the rollout has ended have its cores back."""
    return hardware.learner_threads(busy + (hardware.rollout_threads if rollouts.collecting else 0))


def _rollouts(
    config: TrainConfig, rollout: Rollout, learner: Learner, seed: int, hardware: Hardware, device: torch.device
) -> Rollouts:
    """The rollouts of the run: in turn with the updates, or with --overlap beside them (then with their own
    action draws, as the learner draws its minibatches meanwhile)."""
    ppo, overlap = config.ppo, config.run.overlap

    def storage() -> RolloutStorage:
        policy = learner.policy
        return RolloutStorage(ppo.num_steps, config.env.num_envs, _obs_shape(config), learner.num_actions,
                              policy.hidden_size, device=device, goal_size=policy.goal_size)  # fmt: skip

    draws = torch.Generator().manual_seed(seed) if overlap else learner.generator
    return Rollouts(rollout, learner.policy, storage, draws, hardware.rollout_threads, overlap)


def _obs_shape(config: TrainConfig) -> tuple[int, int, int]:
    res = config.env.resolution
    return (encoder_config(config).channels, res, res)


def _tracker(config: TrainConfig, group: Group) -> RolloutTracker:
    """DD-PPO's preemption: it cuts a straggler's rollout after at least a quarter of it, on whole
    sequences, and never below the steps that keep its minibatch count (and so the ranks'
    all-reduces) the same."""
    ppo, dist = config.ppo, config.distributed
    if dist.sync_frac > 0 and group.distributed and group.store is None:
        raise DistributedError(
            f"rank {group.rank}: --sync-frac needs torch.distributed's rendezvous store, which this "
            f"torch {torch.__version__} does not expose; run without --sync-frac"
        )
    floor = minibatch_floor(ppo, config.env.num_envs, config.policy.recurrent)
    return RolloutTracker(group, dist.sync_frac, min_steps=max(math.ceil(0.25 * ppo.num_steps), floor),
                          granularity=ppo.sequence_length if config.policy.recurrent else 1)  # fmt: skip


def _open_run(
    config: TrainConfig, out: Path, resume: bool, overwrite: bool, hardware: Hardware, group: Group, lock: RunLock
) -> dict | None:
    """Rank 0 locks the run folder, checks it and reads the checkpoint to resume from; every rank
    gets its verdict (an error is raised on every rank) and the checkpoint."""
    prepared: tuple[EmeNavError | None, dict | None] = (None, None)
    if group.is_main:
        try:
            out.mkdir(parents=True, exist_ok=True)
            lock.acquire()
            prepared = (None, _prepare_run(config, out, resume, overwrite, hardware))
        except EmeNavError as exc:
            prepared = (exc, None)
    error, state = group.broadcast(prepared)
    if error is not None:
        raise error
    return state


def _prepare_run(config: TrainConfig, out: Path, resume: bool, overwrite: bool, hardware: Hardware) -> dict | None:
    """Check ``out`` against ``resume``/``overwrite`` and the disk's free space, write config.json;
    the checkpoint to resume from, or None."""
    ckpt_path = prepare_run_folder(out, resume, overwrite)
    state = None
    if ckpt_path is not None:
        saved = TrainConfig.from_json(json.loads((out / "config.json").read_text()), str(out / "config.json"))
        _check_resumable(saved, config, out)
        state = load_checkpoint(ckpt_path)
    write_json_atomic({**config.to_json(), "hardware": hardware.describe()}, out / "config.json")
    return state


def _check_resumable(saved: TrainConfig, config: TrainConfig, out: Path) -> None:
    if saved.distributed.ranks != config.distributed.ranks:
        n = saved.distributed.ranks
        raise DistributedError(
            f"--resume: {out} was trained on {n} rank(s) and this launch has {config.distributed.ranks}; each rank's "
            f"environments, random streams and replay buffer are its own, so resume it on {n} "
            f"({'plain eme-nav train' if n == 1 else f'torchrun --nproc-per-node {n} ...'})"
        )
    # where a dataset lives may change between sessions ($EME_NAV_DATA or --data-root, a moved disk)
    changed = [name for name in changed_settings(saved, config) if name != "env.data_root"]
    extended = changed == ["run.total_steps"] and config.run.total_steps > saved.run.total_steps
    if changed and not extended:
        raise ConfigError(
            f"--resume: {', '.join(changed)} differ from {out / 'config.json'}; resume with the same "
            "settings (only --total-steps may grow, to extend the run)"
        )


def _check_space(
    config: TrainConfig, out: Path, learner: Learner, start_update: int, resuming: bool, group: Group
) -> None:
    """Refuse to start (on every rank) when the run's disk lacks the space it will need."""
    verdict = None
    if group.is_main:
        try:
            check_free_space(out, _run_bytes(config, learner, start_update, resuming))
        except DiskSpaceError as exc:
            verdict = exc
    verdict = group.broadcast(verdict)
    if verdict is not None:
        raise verdict


def _run_bytes(config: TrainConfig, learner: Learner, start_update: int = 0, resuming: bool = False) -> int:
    """What the run will write at its fullest: checkpoints of the policy and the bonus, the kept
    copies, a replay buffer where the bonus keeps one (EME's D_tau), and the metrics."""
    params = sum(p.numel() for m in (learner.policy, learner.bonus) for p in m.parameters() if p.requires_grad)
    frozen = sum(p.numel() for p in learner.bonus.parameters() if not p.requires_grad)
    replay = getattr(learner.bonus, "replay", None)
    bulky = 0
    if replay is not None:
        channels, height, width = _obs_shape(config)
        n = config.env.num_envs
        bulky = replay_bytes(replay.capacity, n * config.ppo.num_steps, n, channels, height, width,
                             learner.num_actions, episode_steps=config.env.episode_steps)  # fmt: skip
    return estimate_run_bytes(
        checkpoint_bytes(params, frozen),
        kept_checkpoints=sum(k > start_update for k in config.run.keep_checkpoints),
        bulky_bytes=bulky * config.distributed.ranks,  # every rank keeps its own
        metrics_rows=config.num_updates - start_update,
        resuming=resuming,
    )


def _build(
    config: TrainConfig, out: Path, state: dict | None, hardware: Hardware, device: torch.device, group: Group
) -> tuple[ExploreVectorEnv, Learner, int, int]:
    """This rank's environments and learner, from the seed or the checkpoint; (envs, learner, update, step)."""
    scenes = split_for_rank(list_scenes(config.env.scenes, config.env.data_root), group.rank, group.world_size)
    envs = ExploreVectorEnv(config.env.num_envs, scenes, config.env_config())
    if config.env.preload_scenes:
        envs.core.preload()
    action_space = envs.single_action_space
    assert isinstance(action_space, spaces.Discrete)
    num_actions = int(action_space.n)
    policy = place(build_policy(config, num_actions), device, hardware.precision)
    spec = bonus_spec(config, num_actions)
    bonus = place(make_bonus(config.bonus.name, replace(spec, seed=spec.seed + RANK_SEED * group.rank)), device,
                  hardware.precision)  # fmt: skip
    bonus.group = group
    learner = Learner(
        policy,
        adam(policy.parameters(), lr=config.ppo.lr, eps=config.ppo.eps),
        bonus,
        RewardNormalizer(config.ppo.gamma, config.env.num_envs, group),
        torch.Generator().manual_seed(config.run.seed + RANK_SEED * group.rank),
        num_actions,
    )
    start_update, global_step = 0, 0
    if state is not None:
        learner.load(state, state["other_ranks"][group.rank - 1] if group.rank > 0 else state)
        start_update, global_step = state["update"], state["global_step"]
        bulky = bulky_checkpoint(out, start_update, group.rank if group.distributed else None)
        if bulky.exists():
            bonus.load_bulky_state(load_checkpoint(bulky))
        elif bonus.bulky_state() and start_update < config.num_updates:
            tqdm.write(f"resume: {bulky} is missing; the bonus's replay buffer starts empty again")
    group.broadcast_module(policy)  # one start on every rank, whatever each rank's seeds did
    group.broadcast_module(bonus)
    return envs, learner, start_update, global_step


def _learn(
    config: TrainConfig,
    learner: Learner,
    filled: RolloutStorage,
    last_value: torch.Tensor,
    update: int,
    group: Group,
    device: torch.device,
    threads: Callable[[], int],
) -> dict:
    """One update from a filled rollout: the bonus, normalised, into GAE; PPO; then the bonus trains.

    ``threads()`` gives each phase its torch threads as it starts. Returns the raw and scaled bonus, PPO's and
    the bonus's statistics, each phase's seconds and the threads of PPO's phase and of the bonus update."""
    ppo, bonus = config.ppo, learner.bonus
    t_bonus = time.perf_counter()
    with torch_threads(ppo_threads := threads()):
        transitions = filled.transitions()
        raw_bonus = bonus.compute(transitions)
        normalise = config.bonus.normalize and config.bonus.name != "none"
        scaled = learner.normalizer(raw_bonus, filled.dones) if normalise else raw_bonus
        advantages, returns = advantages_and_returns(filled, config.coef * scaled, last_value, ppo)
        synchronize(device)
        t_ppo = time.perf_counter()
        batch = PPOBatch(filled.x, transitions.actions, filled.on_device("logprobs"), filled.on_device("values"),
                         advantages, returns, transitions.episode_start, filled.hidden, filled.goal)  # fmt: skip
        clip = ppo.clip_at(update / config.num_updates)
        stats = ppo_update(learner.policy, learner.optimizer, batch, ppo, clip, learner.generator, group)
        synchronize(device)
    t_update = time.perf_counter()
    with torch_threads(bonus_threads := threads()):
        bonus_metrics = bonus.update(transitions)
        synchronize(device)
    t_end = time.perf_counter()
    times = {"start": t_bonus, "end": t_end, "bonus_compute_s": t_ppo - t_bonus, "ppo_s": t_update - t_ppo,
             "bonus_update_s": t_end - t_update, "allreduce_s": group.take_reduce_seconds()}  # fmt: skip
    bonus_stats = {**bonus.stats(), **bonus_metrics}
    return {"raw_bonus": raw_bonus, "reward_bonus": config.coef * scaled, "actions": transitions.actions,
            "stats": stats, "bonus_stats": bonus_stats, "times": times,
            "threads": {"torch_threads": ppo_threads, "torch_threads_bonus_update": bonus_threads}}  # fmt: skip


def _episode_stats(finished: list[tuple[float, float, float, float]], goal_task: bool) -> dict:
    """The finished episodes' mean coverage (± std) and m², and on a goal task their success rate and SPL."""
    columns = np.array(finished, float).reshape(-1, 4)  # coverage, m², success, SPL

    def mean(column: int, digits: int = 4) -> float:
        return round(float(columns[:, column].mean()), digits) if len(columns) else float("nan")

    stats = {
        "episode_coverage": mean(0),
        "episode_coverage_std": round(float(columns[:, 0].std()), 4) if len(columns) else float("nan"),
        "episode_explored_m2": mean(1, 3),
    }
    if goal_task:
        stats.update(episode_success=mean(2), episode_spl=mean(3))
    return stats


def _metrics_row(
    config: TrainConfig,
    update: int,
    global_step: int,
    sps: float,
    seen: list[dict],
    filled: RolloutStorage,
    learned: dict,
    group: Group,
    tracker: RolloutTracker,
) -> dict:
    """One line of metrics.csv: PPO's and the bonus's statistics, episodes, and each phase's seconds."""
    finished = [episode for rank in seen for episode in rank["finished"]]
    times = learned["times"]
    row = {
        "update": update + 1,
        "global_step": global_step,
        "sps": round(sps, 1),
        **{k: round(v, 6) for k, v in learned["stats"].items()},
        "episodes": len(finished),
        **_episode_stats(finished, config.env.task != "explore"),
        "coverage_now": round(float(np.mean([rank["coverage_now"] for rank in seen])), 4),
        "extrinsic_reward_mean": round(filled.rewards.mean().item(), 6),  # 0 in reward-free runs
        "bonus_raw_mean": round(float(np.mean([rank["bonus_raw_mean"] for rank in seen])), 6),
        "bonus_turn_vs_forward": round(turn_vs_forward(learned["raw_bonus"], learned["actions"]), 4),
        **bonus_by_move(
            learned["raw_bonus"],
            move_kinds(
                learned["actions"], filled.poses, filled.next_poses, config.env_config().sim.actions.forward_step
            ),
        ),  # fmt: skip
        "bonus_reward_mean": round(learned["reward_bonus"].mean().item(), 6),
        **{f"bonus_{k}": round(v, 6) for k, v in learned["bonus_stats"].items()},
        "time_rollout_s": round(times["rollout_s"], 3),
        "time_rollout_env_s": round(times["env_s"], 3),
        "time_rollout_policy_s": round(times["policy_s"], 3),
        "time_bonus_compute_s": round(times["bonus_compute_s"], 3),
        "time_ppo_s": round(times["ppo_s"], 3),
        "time_bonus_update_s": round(times["bonus_update_s"], 3),
        "time_update_s": round(times["wall_s"], 3),  # the whole update: with --overlap less than its phases' sum
        **learned["threads"],  # PPO's and the bonus update's: more in the latter once an overlapped rollout ended
        **_cores_busy(times),
    }
    if group.distributed:
        row.update(ranks=config.distributed.ranks, time_allreduce_s=round(times["allreduce_s"], 3))
    if tracker.enabled:
        collected = sum(rank["steps"] for rank in seen) * config.env.num_envs
        preempted = sum(rank["steps"] < config.ppo.num_steps for rank in seen)
        row.update(steps_collected=collected, ranks_preempted=preempted)
    return row


def _cores_busy(times: dict) -> dict[str, float]:
    """The share of the cores this process kept busy over the update, and in its rollout and its learning apart
    (NaN with --overlap, where the two share the time)."""
    learn_s = times["bonus_compute_s"] + times["ppo_s"] + times["bonus_update_s"]
    apart = "cpu_learn_s" in times and "cpu_rollout_s" in times
    return {
        "cores_busy_rollout": round(cores_busy(times["cpu_rollout_s"], times["rollout_s"]), 3) if apart else math.nan,
        "cores_busy_learn": round(cores_busy(times["cpu_learn_s"], learn_s), 3) if apart else math.nan,
        "cores_busy": round(cores_busy(times["cpu_s"], times["wall_s"]), 3),
    }


def _checkpoint(
    config: TrainConfig, out: Path, update: int, global_step: int, learner: Learner, group: Group, keep: bool
) -> None:
    """Write ``ckpt.pt`` (rank 0) with every rank's own state, and each rank's bulky bonus state.

    Shared state (policy, optimizer) and rank 0's own (its envs' running returns, episodic
    counts, random streams) sit where a single process puts them; the other ranks' own state
    goes under ``other_ranks``, so a distributed checkpoint evaluates like any other. The parameters'
    digest on every rank is gathered too: ranks that drifted apart stop the run here."""
    local = learner.state()
    last = update == config.num_updates
    rank = group.rank if group.distributed else None
    bulky = {} if last else learner.bonus.bulky_state()
    if bulky:  # first, so a checkpoint never lacks the bulky state it names
        save_atomic(bulky, bulky_checkpoint(out, update, rank))
    ranks = group.gather((parameter_digest(learner.policy, learner.bonus), local))
    digests = [digest for digest, _ in ranks]
    if len(set(digests)) > 1:
        raise DistributedError(
            f"after update {update} the ranks' parameters differ (digests {digests}): a gradient "
            "or statistic is not being all-reduced; the run stops rather than train apart"
        )
    if group.is_main:
        checkpoint = {
            "policy": learner.policy.state_dict(),
            "optimizer": learner.optimizer.state_dict(),
            **local,
            **({"other_ranks": [state for _, state in ranks[1:]]} if group.distributed else {}),
            "update": update,
            "global_step": global_step,
            "config": config.to_json(),
            "num_actions": learner.num_actions,
            "parameter_digest": digests[0],
        }
        save_atomic(checkpoint, out / CHECKPOINT)
        if keep:
            save_atomic(checkpoint, kept_checkpoint(out, update))
    current = bulky_checkpoint(out, update, rank)
    for stale in out.glob(current.name.replace(f"u{update:05d}", "u*")):
        if last or stale != current:
            stale.unlink()
