"""The live side of training: stepping the environments with the policy into rollout storage."""

from __future__ import annotations

import copy
import threading
import time
from collections.abc import Callable

import numpy as np
import torch

from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.rl.encoder import EncoderConfig, decode_observations, goal_input, pack_observations
from eme_nav.rl.hardware import cpu_seconds, torch_threads
from eme_nav.rl.policy import ActorCritic
from eme_nav.rl.storage import RolloutStorage


class Rollout:
    """The live side of training: the envs' current observations, episode starts and GRU state.

    ``time_env`` / ``time_policy`` add up the seconds spent stepping the environments and in
    everything else of the rollout (packing, moving and decoding observations, the policy).
    """

    def __init__(self, envs: ExploreVectorEnv, encoder: EncoderConfig, seed: int, hidden: torch.Tensor):
        self.envs, self.encoder = envs, encoder
        self.device = hidden.device
        self._pinned: torch.Tensor | None = None
        obs, _ = envs.reset(seed=seed)
        self.x = self.network_input(obs)
        self.goal = self.goal_of(obs)
        self.pose = torch.as_tensor(obs["pose"])
        self.episode_start = torch.ones(envs.num_envs, dtype=torch.bool)
        self.hidden = hidden
        self.time_env = self.time_policy = 0.0

    def network_input(self, obs: dict[str, np.ndarray], step: bool = True) -> torch.Tensor:
        """Observations packed as uint8 on the CPU, moved to the device (through pinned memory
        to a GPU) and decoded there into the networks' float input.

        ``step``: the envs' per-step observation, packed into one reused pinned buffer (its copy
        has finished by the next step: the policy's actions are read back in between); anything
        else (episode ends' final observations) gets a buffer of its own."""
        if self.device.type != "cuda":
            return decode_observations(pack_observations(obs, self.encoder), self.encoder)
        if step and self._pinned is not None:
            packed = pack_observations(obs, self.encoder, out=self._pinned)
        else:
            packed = pack_observations(obs, self.encoder).pin_memory()
            if step:
                self._pinned = packed
        return decode_observations(packed.to(self.device, non_blocking=True), self.encoder)

    def goal_of(self, obs: dict[str, np.ndarray]) -> torch.Tensor | None:
        """The goal's features on the device (None on exploration)."""
        goal = goal_input(obs)
        return None if goal is None else goal.to(self.device)

    def collect(
        self,
        policy: ActorCritic,
        storage: RolloutStorage,
        generator: torch.Generator,
        stop: Callable[[int], bool] | None = None,
    ):
        """Fill ``storage`` with one rollout; returns (finished episodes' (coverage, m², success, SPL), last info,
        V(last obs)); success and SPL are NaN on exploration.

        ``storage.next_x[t]`` is the true next observation: at an episode end, the vector env's
        ``final_obs``; truncated episodes also get ``storage.bootstrap[t] = V(final obs)``.
        ``stop(steps)``, asked after every step, may end the rollout early (DD-PPO's preemption);
        ``storage.steps`` says how many steps it holds, and the next rollout goes on from there.
        """
        storage.bootstrap.zero_()
        finished: list[tuple[float, float, float, float]] = []
        info: dict = {}
        clock = time.perf_counter
        storage.steps = storage.num_steps
        for t in range(storage.num_steps):
            start = clock()
            storage.hidden[t] = self.hidden
            with torch.no_grad():
                action, logp, value, logits, self.hidden = policy.act(
                    self.x, self.hidden, self.episode_start, generator, self.goal
                )
            acted = clock()
            next_obs, reward, terminated, truncated, info = self.envs.step(action.numpy())
            stepped = clock()
            self.time_env += stepped - acted
            storage.x[t], storage.poses[t], storage.episode_start[t] = self.x, self.pose, self.episode_start
            if self.goal is not None:
                storage.goal[t] = self.goal
            storage.actions[t], storage.logprobs[t], storage.values[t], storage.logits[t] = action, logp, value, logits
            storage.rewards[t] = torch.as_tensor(reward, dtype=torch.float32)
            storage.terminated[t] = torch.as_tensor(terminated)
            storage.truncated[t] = torch.as_tensor(truncated)
            self.x = self.network_input(next_obs)
            self.goal = self.goal_of(next_obs)
            self.pose = torch.as_tensor(next_obs["pose"])
            storage.next_x[t], storage.next_poses[t] = self.x, self.pose
            done = np.flatnonzero(terminated | truncated)
            if done.size:  # the true last observation of each finished episode
                finals = {k: np.stack([info["final_obs"][i][k] for i in done]) for k in next_obs}
                storage.next_x[t, done] = self.network_input(finals, step=False)
                storage.next_poses[t, done] = torch.as_tensor(finals["pose"])
                cut = done[truncated[done]]
                if cut.size:
                    rows = torch.as_tensor(cut, device=self.device)
                    ended = self.goal_of({k: v[truncated[done]] for k, v in finals.items()})
                    with torch.no_grad():
                        _, v_end, _ = policy(storage.next_x[t, rows], self.hidden[rows],
                                             torch.zeros(len(cut), dtype=torch.bool), ended)  # fmt: skip
                    storage.bootstrap[t, cut] = v_end.float().cpu()
                final = info["final_info"]
                nan = np.full(len(next_obs["pose"]), np.nan)
                success, spl = final.get("success", nan), final.get("spl", nan)
                finished += [(float(final["coverage"][i]), float(final["explored_m2"][i]), float(success[i]),
                              float(spl[i])) for i in done]  # fmt: skip
            self.episode_start = torch.as_tensor(terminated | truncated)
            self.time_policy += (acted - start) + (clock() - stepped)
            if stop is not None and t + 1 < storage.num_steps and stop(t + 1):
                storage.steps = t + 1
                break
        start = clock()
        with torch.no_grad():
            _, last_value, _ = policy(self.x, self.hidden, self.episode_start, self.goal)
        last_value = last_value.float().cpu()
        self.time_policy += clock() - start
        return finished, info, last_value


class BackgroundRollout:
    """One rollout collected on a thread while the main thread learns (``--overlap``).

    ``policy`` is the acting copy, which the learner does not touch until :meth:`result` has
    returned; ``generator`` is the rollout's own (the learner's draws its minibatches meanwhile).
    The ray caster and torch release the GIL, so the two share the cores. The policy runs on
    ``threads`` torch threads: set in the thread before the learner sets its own (a thread's
    OpenMP count stays its own once set; setting it also changes the process's default, which the
    learner then sets again, so the thread never restores it). ``seconds``: the rollout's own wall
    time; ``times``: its environment and policy seconds."""

    def __init__(
        self,
        rollout: Rollout,
        policy: ActorCritic,
        storage: RolloutStorage,
        generator: torch.Generator,
        threads: int,
    ):
        self._abandoned = False
        self._outcome: tuple | None = None
        self._error: BaseException | None = None
        started = time.perf_counter()
        self.seconds = 0.0
        self.times = (0.0, 0.0)

        ready = threading.Event()

        def collect() -> None:
            torch.set_num_threads(threads)
            ready.set()
            rollout.time_env = rollout.time_policy = 0.0
            try:  # collect() runs the policy without gradients itself
                self._outcome = rollout.collect(policy, storage, generator, stop=lambda steps: self._abandoned)
            except BaseException as exc:  # raised again in the main thread by result()
                self._error = exc
            self.seconds = time.perf_counter() - started
            self.times = (rollout.time_env, rollout.time_policy)

        self._thread = threading.Thread(target=collect, name="rollout", daemon=True)
        self._thread.start()
        ready.wait()  # its threads are set before the caller sets the learner's

    def result(self) -> tuple:
        """The rollout's ``(finished episodes, last info, V(last obs))``, once it has ended."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._outcome is not None
        return self._outcome

    @property
    def running(self) -> bool:
        """Still collecting (its thread's cores are still busy)."""
        return self._thread.is_alive()

    def abandon(self) -> None:
        """End the rollout after its current step and wait for it (the run stops; it is not learned from)."""
        self._abandoned = True
        self._thread.join()


class Rollouts:
    """Where each update's rollout comes from: collected when :meth:`take` asks, or, with ``overlap``,
    collected beside the last update (:meth:`start_next`) into a second storage by a copy of the policy
    from before that update; the two storages take turns, so the one learned from is never written."""

    def __init__(
        self,
        rollout: Rollout,
        policy: ActorCritic,
        storage: Callable[[], RolloutStorage],
        draws: torch.Generator,
        threads: int,
        overlap: bool = False,
    ):
        self.rollout, self.draws, self.threads = rollout, draws, threads
        self.storage = storage()
        self.spare = storage() if overlap else None
        self.acting = copy.deepcopy(policy).requires_grad_(False) if overlap else policy
        self.pending: BackgroundRollout | None = None

    def take(self, stop: Callable[[int], bool]) -> tuple[RolloutStorage, list, dict, torch.Tensor, dict]:
        """The update's filled rollout, its finished episodes, last info, V(last obs), and its seconds
        (``cpu_rollout_s`` only when it ran alone)."""
        if self.pending is None:
            start, cpu = time.perf_counter(), cpu_seconds()
            self.rollout.time_env = self.rollout.time_policy = 0.0
            with torch_threads(self.threads):
                finished, info, last_value = self.rollout.collect(self.acting, self.storage, self.draws, stop=stop)
            times = {"rollout_s": time.perf_counter() - start, "cpu_rollout_s": cpu_seconds() - cpu,
                     "env_s": self.rollout.time_env, "policy_s": self.rollout.time_policy}  # fmt: skip
        else:
            finished, info, last_value = self.pending.result()
            times = {"rollout_s": self.pending.seconds, "env_s": self.pending.times[0],
                     "policy_s": self.pending.times[1]}  # fmt: skip
            assert self.spare is not None
            self.storage, self.spare, self.pending = self.spare, self.storage, None
        return self.storage.filled(), finished, info, last_value, times

    def start_next(self, policy: ActorCritic) -> None:
        """With ``overlap``: start collecting the next rollout with ``policy`` as it is now, before its update."""
        if self.spare is not None:
            self.acting.load_state_dict(policy.state_dict())
            self.pending = BackgroundRollout(self.rollout, self.acting, self.spare, self.draws, self.threads)

    @property
    def beside(self) -> bool:
        """A rollout was started beside this update (its CPU time and the learner's are then one)."""
        return self.pending is not None

    @property
    def collecting(self) -> bool:
        """The rollout beside the learner is still running now (it may end before the update does)."""
        return self.pending is not None and self.pending.running

    def abandon(self) -> None:
        """Stop a rollout in flight (the run stops; it is not learned from)."""
        if self.pending is not None:
            self.pending.abandon()
            self.pending = None
