"""N exploring agents in one process: one ray cast per scene per step, Gymnasium's vector API.

Auto-reset is ``SAME_STEP``: when an episode ends, ``step`` returns the first observation of
the next episode, and the finished episode's last observation and info sit in
``info["final_obs"]`` / ``info["final_info"]`` (masked by ``info["_final_obs"]``), so a
learner bootstraps from the true terminal observation rather than the new episode's start.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from eme_nav.env.core import EnvConfig, ExploreCore, action_space, observation_space
from eme_nav.errors import ConfigError


class ExploreVectorEnv(VectorEnv):
    """``num_envs`` agents over the same scene list; each draws its own scene at every reset.

    With ``autoreset=False`` finished episodes are left as they are (``AutoresetMode.DISABLED``):
    the simulator still holds each agent's path and explored map, e.g. for drawing them, and an agent
    whose episode ended stands still (its info keeps the episode's end) until ``reset``.
    ``reset(options={"starts": [{"position": ..., "yaw": ...}, ...]})`` starts each env where its
    entry says (one per env; habitat's episode starts in evaluation).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        scenes="train",
        config: EnvConfig | None = None,
        autoreset: bool = True,
        data_root: str | None = None,
    ):
        self.config = config or EnvConfig()
        self.autoreset = autoreset
        if not autoreset:  # the caller resets; finished agents keep their episode for inspection
            self.metadata = {**self.metadata, "autoreset_mode": AutoresetMode.DISABLED}
        self.num_envs = int(num_envs)
        self.core = ExploreCore(scenes, self.num_envs, self.config, data_root)
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space(self.config)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator] = []
        self._ended = np.zeros(self.num_envs, bool)  # without auto-reset: episodes that ended since the reset

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        if seed is not None and self.core.noise_seed is None:
            self.core.noise_seed = int(np.asarray(seed).reshape(-1)[0])
        if seed is not None:
            self.core.goal_pools.clear()  # a seed repeats its episodes
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = np.random.SeedSequence(seed).spawn(self.num_envs)
            self._rngs = [np.random.default_rng(s) for s in seeds]
        else:
            self._rngs = [np.random.default_rng(s) for s in seed]
        starts = (options or {}).get("starts")  # one options dict per env, e.g. habitat's episode starts
        if starts is not None and len(starts) != self.num_envs:
            raise ConfigError(
                f"reset option starts has {len(starts)} entries for {self.num_envs} envs: give one per env"
            )
        for i in range(self.num_envs):
            self.core.reset_agent(i, self._rngs[i], {**(options or {}), **starts[i]} if starts is not None else options)
        self._ended[:] = False
        views = self.core.observe()
        return self._batch(views), self._infos([self.core.info(i) for i in range(self.num_envs)])

    @property
    def ended(self) -> np.ndarray:
        """Without auto-reset: which episodes have ended since the last reset (with it: none stays ended)."""
        return self._ended.copy()

    def step(self, actions):
        if not self._rngs:
            raise RuntimeError("call reset() before step()")
        actions = self.core.check_actions(actions)
        still = None if self.autoreset else self._ended.copy()
        results, terminated = self.core.move(actions, still)
        collided = np.array([r.collided for r in results])
        truncated = (self.core.steps >= self.config.episode_steps) & ~terminated
        if still is not None:  # an ended episode reports its end once
            truncated &= ~still
            self._ended |= terminated | truncated
        n = self.num_envs
        rewards = np.zeros(n, np.float32)
        final_obs = np.full(n, None, dtype=object)
        final_info: list[dict | None] = [None] * n
        # an episode that ended where the agent stood still (STOP) needs no cast for its last view: it ends and the
        # next one starts before the step's render, so one cast makes the new episodes' first views too
        done = np.flatnonzero(terminated | truncated) if self.autoreset else np.zeros(0, np.int64)
        early = done[self.core.views_kept(done)] if done.size else done
        later = np.setdiff1d(done, early)

        def end(i: int, last: dict[str, np.ndarray]) -> None:  # keep the episode's last view and info; start anew
            final_obs[i] = {k: v[i].copy() for k, v in last.items()}
            final_info[i] = self.core.info(i, bool(collided[i]))
            self.core.reset_agent(i, self._rngs[i], None)

        if len(early):
            ended = self._batch(self.core.observe(agents=early))
            for i in early:
                rewards[i] = self.core.reward(i, bool(truncated[i]))
                end(i, ended)
        views = self.core.observe()
        for i in np.setdiff1d(np.arange(n), early):
            rewards[i] = self.core.reward(i, bool(truncated[i]))
        if still is not None:
            rewards[still] = 0.0
        obs = self._batch(views)
        if len(later):
            for i in later:
                end(i, obs)
            fresh = self._batch(self.core.observe(agents=later))  # the new episodes' first views
            for k, v in fresh.items():
                obs[k][later] = v[later]
        per = [self.core.info(i, bool(collided[i])) for i in range(n)]
        infos = self._infos(per)
        if len(early) or len(later):
            mask = np.zeros(n, bool)
            mask[early] = mask[later] = True
            ends = self._infos([f if f is not None else p for f, p in zip(final_info, per)])
            infos.update(final_obs=final_obs, _final_obs=mask, final_info=ends, _final_info=mask)
        return obs, rewards, terminated, truncated, infos

    def _batch(self, views) -> dict[str, np.ndarray]:
        """The views as a batched observation (the renderer's arrays are fresh each step: no copies)."""
        obs = {
            "rgb": views.rgb,
            "depth": views.depth[..., None],
            "pose": np.array(
                [[*a.state.position, a.state.yaw_deg] for a in map(self.core.agent, range(self.num_envs))], np.float32
            ),
        }
        if self.config.semantic:
            obs["semantic"] = views.instance[..., None]
            obs["category"] = views.category[..., None]
        if self.config.task.goal:
            goals = [self.core.goal_observation(i) for i in range(self.num_envs)]
            obs.update({k: np.stack([g[k] for g in goals]) for k in goals[0]})
        return obs

    @staticmethod
    def _infos(per: list[dict]) -> dict[str, np.ndarray]:
        """Per-agent info dicts as one dict of arrays."""
        return {key: np.array([p[key] for p in per]) for key in per[0]}
