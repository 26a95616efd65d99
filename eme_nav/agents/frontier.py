"""Classical frontier exploration on the true navigable map: the strong reference for learned coverage.

On ObjectGoal it explores so until the goal category first shows in its semantic view, then takes the
shortest path to the category's view points and stops there (the classical modular ObjectNav agent, with a
perfect detector).

Each agent drives to its nearest frontier (explorable cells it has not yet explored that touch
its explored area, read from its own coverage tracker, i.e. the very coverage being measured)
along the shortest grid path, with the learner's actions (forward, turn left, turn right). It
reads the simulator's true pose and map and never the pixels, so it shows what a policy that
knew the map and its own coverage would reach in the same step budget.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from eme_nav.agents.shortest_path import ShortestPathAgent
from eme_nav.agents.steering import LEFT, continuous_cell, steer
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.scene.navmap import NavMap
from eme_nav.sim.simulator import Agent

_EIGHT = np.ones((3, 3), bool)


@dataclass(frozen=True)
class FrontierConfig:
    """Planner settings.

    Attributes:
        min_cluster: frontier clusters (8-connected) with fewer cells are specks (behind furniture,
            in corners), skipped while a larger cluster remains. 15 cells is 0.75 m of frontier,
            just under a doorway's passable width; 3 cells wasted ~5 coverage points at 500 steps
            on the test houses chasing specks.
        lookahead: metres along the path to the waypoint the agent steers at (cut short where the
            straight line to it leaves the navigable map), so it does not zig-zag on grid steps.
        replan_every: steps between replans while nothing else triggers one (new frontiers appear).
        hysteresis: metres a new frontier must be closer than the current goal to replace it, so
            the goal does not flip between two similar frontiers.
        off_path: metres from the planned path at which the agent replans (after a slide).
        max_collisions: collisions while pursuing one goal after which it is given up.
        give_up_radius: metres around a given-up goal that are no longer goals this episode.
    """

    min_cluster: int = 15
    lookahead: float = 0.6
    replan_every: int = 10
    hysteresis: float = 1.0
    off_path: float = 0.3
    max_collisions: int = 5
    give_up_radius: float = 0.3


@dataclass(frozen=True)
class _Region:
    """One component of one storey: the agent's explorable cells and their step graph."""

    keep: np.ndarray  # (M,) flat cell indices of the component
    local: np.ndarray  # (H*W,) index into keep, -1 outside the component
    graph: csr_matrix  # (M, M) step graph restricted to the component, metres
    mask: np.ndarray  # (H, W) bool, the component
    box: tuple[slice, slice]  # bounding box of the component, one cell of margin


@dataclass
class _Plan:
    goal: int  # flat cell index of the goal frontier cell
    path: np.ndarray  # (K, 2) int cells (row, col) from the agent's cell at plan time to the goal
    arc: np.ndarray  # (K,) metres along the path
    progress: int = 0  # index of the path cell nearest the agent
    age: int = 0  # steps since the plan was made
    collisions: int = 0  # collisions while pursuing this goal (kept across replans to the same goal)


class FrontierAgent:
    """Nearest-frontier exploration for every env of an :class:`ExploreVectorEnv`.

    A new episode (``info["steps"] == 0``, which SAME_STEP auto-reset reports on the step that
    resets) drops the env's plan. With no frontier left the agent turns in place.
    """

    def __init__(self, config: FrontierConfig | None = None) -> None:
        self.config = config or FrontierConfig()
        self._env: ExploreVectorEnv | None = None
        self._regions: dict[tuple[int, int, int], _Region] = {}
        self._plans: list[_Plan | None] = []
        self._given_up: list[np.ndarray | None] = []
        self._seen = np.zeros(0, bool)  # ObjectGoal: the goal category has shown in the env's view this episode
        self._oracle = ShortestPathAgent()

    def reset(self, env: ExploreVectorEnv, seed: int | None = None) -> None:
        """Bind to ``env`` (already reset); ``seed`` is unused: the policy is deterministic."""
        if not env.core.started:
            raise RuntimeError("reset the env before the agent: the agent reads its simulator")
        if env.config.task.name == "objectgoal":
            if not env.config.semantic:
                raise RuntimeError(
                    "on ObjectGoal the frontier agent looks for the category: give the env semantic=True"
                )
            self._oracle.reset(env)
        self._env = env
        self._regions = {}
        self._plans = [None] * env.num_envs
        self._given_up = [None] * env.num_envs
        self._seen = np.zeros(env.num_envs, bool)

    def act(self, obs: dict[str, np.ndarray], info: dict) -> np.ndarray:
        if self._env is None:
            raise RuntimeError("call reset(env) before act()")
        if not self._env.core.started:
            raise RuntimeError("reset the env before the agent: the agent reads its simulator")
        sim = self._env.core.sim
        steps = np.asarray(info["steps"])
        collided = np.asarray(info["collision"], bool)
        actions = np.empty(self._env.num_envs, np.int64)
        for i, agent in enumerate(sim.agents):
            if agent is None:
                raise RuntimeError(f"agent {i} of the env was never reset: reset the env before act()")
            if steps[i] == 0:
                self._plans[i] = None
                self._given_up[i] = None
                self._seen[i] = False
            if self._env.config.task.name == "objectgoal" and (self._seen[i] or self._sees_goal(i, obs)):
                self._seen[i] = True
                actions[i] = self._oracle.action(i)
                continue
            actions[i] = self._act_one(i, agent, sim.worlds[agent.world].navmap, bool(collided[i] and steps[i] > 0))
        return actions

    def _sees_goal(self, i: int, obs: dict[str, np.ndarray]) -> bool:
        """Whether env ``i``'s semantic view shows its goal category."""
        assert self._env is not None
        core = self._env.core
        goal = core.goals[i]
        assert goal is not None and goal.category is not None  # an ObjectGoal episode
        names = core.sim.worlds[core.agent(i).world].scene.category_names
        ids = [c for c, name in names.items() if name == goal.category]
        return bool(np.isin(obs["category"][i], ids).any())

    def _act_one(self, i: int, agent: Agent, nav: NavMap, collided: bool) -> int:
        cfg = self.config
        region = self._region(agent, nav)
        explored = agent.coverage.explored(0)
        given_up = self._given_up[i]
        if given_up is None:
            given_up = self._given_up[i] = np.zeros(nav.shape, bool)
        pos_rc = continuous_cell(nav, agent.state.position)
        plan = self._plans[i]
        keep_goal = None
        if plan is not None:
            plan.age += 1
            plan.collisions += collided
            if plan.collisions >= cfg.max_collisions:
                self._give_up(i, plan.goal, nav)
                plan = None
            elif explored.flat[plan.goal]:
                plan = None
            elif collided or plan.age >= cfg.replan_every or not self._locate(plan, pos_rc, nav):
                keep_goal, plan = plan, None
        if plan is None:
            plan = self._plan(agent, nav, region, explored, given_up, keep_goal)
            self._plans[i] = plan
        if plan is None:
            return LEFT  # no frontier left: coverage is complete, keep looking around
        return self._steer(plan, pos_rc, agent.state.yaw_deg, region.mask)

    def _region(self, agent: Agent, nav: NavMap) -> _Region:
        """The step graph of the start's component, built once per (world, storey, component)."""
        storey = nav.storeys[agent.state.storey]
        r, c = nav.world_to_cell(agent.start)
        label = int(storey.component[r, c])
        key = (agent.world, storey.index, label)
        if key not in self._regions:
            mask = storey.component == label
            keep = np.flatnonzero(mask)
            local = np.full(mask.size, -1, np.int64)
            local[keep] = np.arange(keep.size)
            rows, cols = np.nonzero(mask)
            box = (slice(max(rows.min() - 1, 0), rows.max() + 2), slice(max(cols.min() - 1, 0), cols.max() + 2))
            self._regions[key] = _Region(keep, local, storey.graph[keep][:, keep].tocsr(), mask, box)
        return self._regions[key]

    def _frontier(self, region: _Region, explored: np.ndarray, given_up: np.ndarray) -> np.ndarray:
        """Local indices of goal cells: unexplored explorable cells 8-adjacent to explored ones."""
        box = region.box
        seen = explored[box]
        cells = region.mask[box] & ~seen & ~given_up[box] & ndimage.binary_dilation(seen, _EIGHT)
        labels, n = ndimage.label(cells, _EIGHT)
        if n == 0:
            return np.empty(0, np.int64)
        big = np.bincount(labels.ravel()) >= self.config.min_cluster
        big[0] = False
        chosen = big[labels] if big.any() else labels > 0  # only specks left: they are what remains
        rows, cols = np.nonzero(chosen)
        flat = (rows + box[0].start) * region.mask.shape[1] + cols + box[1].start
        return region.local[flat]

    def _plan(
        self,
        agent: Agent,
        nav: NavMap,
        region: _Region,
        explored: np.ndarray,
        given_up: np.ndarray,
        previous: _Plan | None,
    ) -> _Plan | None:
        """Shortest path to the nearest frontier (or to the previous goal, within the hysteresis)."""
        frontier = self._frontier(region, explored, given_up)
        if frontier.size == 0:
            return None
        r, c = nav.world_to_cell(agent.state.position)
        source = int(region.local[r * nav.shape[1] + c])
        if source < 0:
            raise RuntimeError(f"agent at {agent.state.position.tolist()} is off its start's component")
        dist, pred = dijkstra(region.graph, directed=True, indices=source, return_predecessors=True)
        goal = int(frontier[np.argmin(dist[frontier])])
        collisions = 0
        if previous is not None:
            old = int(region.local[previous.goal])
            if not given_up.flat[previous.goal] and dist[old] <= dist[goal] + self.config.hysteresis:
                goal, collisions = old, previous.collisions
        chain = [goal]
        while chain[-1] != source:
            chain.append(int(pred[chain[-1]]))
        flat = region.keep[np.array(chain[::-1])]
        path = np.stack(np.unravel_index(flat, nav.shape), axis=1)
        step = np.linalg.norm(np.diff(path, axis=0), axis=1) * nav.config.cell_size
        return _Plan(goal=int(flat[-1]), path=path, arc=np.concatenate([[0.0], np.cumsum(step)]), collisions=collisions)

    def _locate(self, plan: _Plan, pos_rc: np.ndarray, nav: NavMap) -> bool:
        """Advance ``plan.progress`` to the path cell nearest the agent; False when it has strayed."""
        window = plan.path[plan.progress : plan.progress + 40]
        d = np.linalg.norm(window + 0.5 - pos_rc, axis=1)
        k = int(np.argmin(d))
        plan.progress += k
        return bool(d[k] * nav.config.cell_size <= self.config.off_path)

    def _steer(self, plan: _Plan, pos_rc: np.ndarray, yaw_deg: float, mask: np.ndarray) -> int:
        """Turn toward the farthest path cell within the lookahead in straight line of sight; else go."""
        p = plan.progress
        ahead = np.flatnonzero((plan.arc > plan.arc[p]) & (plan.arc <= plan.arc[p] + self.config.lookahead))
        if ahead.size == 0:
            ahead = np.array([min(p + 1, len(plan.path) - 1)])
        assert self._env is not None  # act() checked it
        return steer(pos_rc, yaw_deg, plan.path[ahead] + 0.5, mask, self._env.config.sim.actions.turn_angle)

    def _give_up(self, i: int, goal: int, nav: NavMap) -> None:
        """Mark a disk around a goal the agent keeps bumping into short of, so it is not chosen again."""
        r, c = np.unravel_index(goal, nav.shape)
        k = int(math.ceil(self.config.give_up_radius / nav.config.cell_size))
        rs, cs = slice(max(r - k, 0), r + k + 1), slice(max(c - k, 0), c + k + 1)
        rr, cc = np.ogrid[rs, cs]
        given_up = self._given_up[i]
        assert given_up is not None  # _act_one makes it before any plan exists
        given_up[rs, cs] |= (rr - r) ** 2 + (cc - c) ** 2 <= k * k
