"""The shortest-path oracle of the goal tasks: SPL's own check.

Each agent follows the shortest grid path to its goal (the goal field's next cells, so no search
per step) with the learner's actions and calls STOP once within the task's success distance. It
reads the simulator's true pose and goal, never the pixels; its SPL is 1 up to the grid and the
actuation (0.25 m steps, whole turns), which is what the metric should give a perfect agent.
"""

from __future__ import annotations

import numpy as np

from eme_nav.agents.steering import STOP, continuous_cell, steer
from eme_nav.env.tasks import GoalState
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.sim.simulator import Agent


class ShortestPathAgent:
    """The oracle for every env of an :class:`ExploreVectorEnv` on a goal task.

    ``lookahead``: metres along the path to the waypoint steered at (cut short where the straight line to
    it leaves the map), so it does not zig-zag on grid steps.
    """

    def __init__(self, lookahead: float = 0.6) -> None:
        self.lookahead = lookahead
        self._env: ExploreVectorEnv | None = None

    def reset(self, env: ExploreVectorEnv, seed: int | None = None) -> None:
        """Bind to ``env`` (already reset, on a goal task); ``seed`` is unused: the policy is deterministic."""
        if not env.config.task.goal:
            raise RuntimeError(f"the shortest-path agent needs a goal task; this env's task is {env.config.task.name}")
        if not env.core.started:
            raise RuntimeError("reset the env before the agent: the agent reads its simulator")
        self._env = env

    def act(self, obs: dict[str, np.ndarray], info: dict) -> np.ndarray:
        if self._env is None:
            raise RuntimeError("call reset(env) before act()")
        return np.array([self.action(i) for i in range(self._env.num_envs)], np.int64)

    def action(self, i: int) -> int:
        """Env ``i``'s action: STOP within the success distance, else along the shortest path."""
        if self._env is None:
            raise RuntimeError("call reset(env) before act()")
        goal = self._env.core.goals[i]
        if goal is None:
            raise RuntimeError(f"env {i} has no goal: reset the env before act()")
        if goal.distance <= self._env.config.task.stop_within:
            return STOP
        return self._toward(self._env.core.agent(i), goal)

    def _toward(self, agent: Agent, goal: GoalState) -> int:
        """The action along the shortest path from the agent's cell."""
        assert self._env is not None
        nav = self._env.core.sim.worlds[agent.world].navmap
        w = nav.shape[1]
        rc = nav.world_to_cell(agent.state.position)
        nxt = goal.full_field().next_cell.ravel()
        cells, flat, length = [], int(rc[0] * w + rc[1]), 0.0
        while length <= self.lookahead:
            step = int(nxt[flat])
            if step < 0:  # the goal cell
                break
            length += float(np.hypot(*np.subtract(divmod(step, w), divmod(flat, w)))) * nav.config.cell_size
            cells.append(divmod(step, w))
            flat = step
        if not cells:  # on the goal cell itself, yet outside the success distance: never with a goal cell
            cells.append(tuple(rc))
        ends = np.array(cells, np.float64) + 0.5
        mask = nav.storeys[goal.field.storey].navigable
        return steer(continuous_cell(nav, agent.state.position), agent.state.yaw_deg, ends, mask,
                     self._env.config.sim.actions.turn_angle)  # fmt: skip
