"""Scenes, agents, sensors and coverage stitched together: the simulator the environments drive.

A :class:`World` holds everything one scene needs and that every agent in it shares (the
Embree structure, the navigable map, the renderer). A :class:`Simulator` moves N agents,
each in one of several worlds, and renders them with one ray cast per world per step.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from eme_nav.errors import ConfigError, NavigationError
from eme_nav.render.camera import CameraConfig, world_rays
from eme_nav.render.renderer import Renderer, Views
from eme_nav.scene.accel import RayCaster
from eme_nav.scene.load import LoadConfig, load_scene, release_freed_memory
from eme_nav.scene.mesh import Scene, combine_scenes
from eme_nav.scene.navmap import NavConfig, NavMap, build_navmap
from eme_nav.sim.agent import ActionConfig, AgentState, Mover, StepResult
from eme_nav.sim.coverage import CoverageConfig, CoverageTracker, GridFrame
from eme_nav.sim.geodesic import Geodesics, GoalField
from eme_nav.sim.noisy_tv import NoisyTVConfig, add_noisy_tv
from eme_nav.sim.object_goals import OBJECTNAV_CATEGORIES, ObjectGoal, instances_of, object_goal


@dataclass(frozen=True)
class SimConfig:
    """Everything about the simulated agent and its sensors (Habitat's defaults throughout).

    ``coverage.hfov`` and ``coverage.sensor_height`` are taken from ``camera`` so that the
    depth-projected coverage always matches the images.

    ``start_clearance``: a sampled start heading must see at least this far (metres) along its
    centre and ±15° at camera height; a draw that faces a wall closer than that is redrawn (up to
    15 times, then the most open of the draws). Without it an episode can begin at arm's length
    from a wall, looking at it. 0 keeps the first uniform draw.
    """

    camera: CameraConfig = CameraConfig()
    nav: NavConfig = NavConfig()
    actions: ActionConfig = ActionConfig()
    coverage: CoverageConfig = CoverageConfig()
    load: LoadConfig = LoadConfig()
    noisy_tv: bool = False
    tv: NoisyTVConfig = NoisyTVConfig()
    start_clearance: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.start_clearance < 10.0:
            raise ConfigError(f"must be in [0, 10) metres, got {self.start_clearance!r}", "start_clearance")
        cov = replace(self.coverage, hfov=self.camera.hfov, sensor_height=self.camera.sensor_height)
        object.__setattr__(self, "coverage", cov)


class World:
    """One scene and the structures all its agents share."""

    def __init__(self, scene: Scene, config: SimConfig = SimConfig()):
        caster = RayCaster(scene.vertices, scene.faces)
        self.navmap: NavMap = build_navmap(scene.vertices, scene.faces, caster, config.nav, name=str(scene.path))
        self.tv_texture: int | None = None
        self.tv_faces = np.zeros(0, np.int64)
        if config.noisy_tv:
            scene, self.tv_texture = add_noisy_tv(scene, self.navmap, caster, config.tv)
            self.tv_faces = np.flatnonzero(scene.face_material == self.tv_texture)
            caster = RayCaster(scene.vertices, scene.faces)
        self.scene = scene
        self.caster = caster
        self.renderer = Renderer(scene, caster, config.camera)
        self.refresh_tv(np.random.default_rng(0))
        self.mover = Mover(self.navmap, caster, config.actions)
        self.frame = GridFrame.from_navmap(self.navmap)
        self.sensor_height = config.camera.sensor_height
        self.geodesics = Geodesics(self.navmap)  # the goals' distance fields, made when first asked for
        self._object_goals: dict[str, list[ObjectGoal]] = {}
        self._categories: list[str] | None = None
        self._category_fields: dict[tuple[str, int], GoalField] = {}
        if any(m.texture is not None for m in scene.materials):
            release_freed_memory()  # decoded full-size textures were shrunk (a full gc costs ~1 s, so only then)

    def view_clearance(self, position: np.ndarray, yaws_deg: np.ndarray) -> np.ndarray:
        """How far (metres) the camera at ``position`` sees along each heading: the nearest hit
        of three horizontal rays, at the heading and ±15° (one cast for all headings)."""
        angles = np.radians(np.asarray(yaws_deg, np.float64)[:, None] + np.array([-15.0, 0.0, 15.0]))
        eye = np.asarray(position, np.float64) + [0.0, 0.0, self.sensor_height]
        rays = np.zeros((*angles.shape, 6), np.float32)
        rays[..., :3] = eye
        rays[..., 3], rays[..., 4] = np.cos(angles), np.sin(angles)
        return self.caster.distance(rays.reshape(-1, 6)).reshape(angles.shape).min(1)

    def start_yaw(self, position: np.ndarray, rng: np.random.Generator, clearance: float) -> float:
        """A uniform heading that does not face a wall within ``clearance`` metres (see
        :class:`SimConfig`); the first draw is kept when open, so open starts are unchanged."""
        yaw = float(rng.uniform(0.0, 360.0))
        if clearance <= 0 or self.view_clearance(position, np.array([yaw]))[0] >= clearance:
            return yaw
        yaws = np.concatenate([[yaw], rng.uniform(0.0, 360.0, 15)])
        seen = self.view_clearance(position, yaws)
        open_ = np.flatnonzero(seen >= clearance)
        return float(yaws[open_[0]] if open_.size else yaws[np.argmax(seen)])

    def object_goals(self, category: str) -> list[ObjectGoal]:
        """The scene's instances of ``category`` that some navigable cell sees (made once per category)."""
        if category not in self._object_goals:
            goals = (object_goal(self.scene, self.navmap, self.caster, i, self.sensor_height)
                     for i in instances_of(self.scene, category))  # fmt: skip
            self._object_goals[category] = [g for g in goals if g is not None]
        return self._object_goals[category]

    def goal_categories(self) -> list[str]:
        """ObjectNav's categories (habitat's MP3D list, in its order) this scene has a goal object of."""
        if self._categories is None:
            self._categories = [c for c in OBJECTNAV_CATEGORIES if self.object_goals(c)]
        return self._categories

    def category_field(self, category: str, storey: int) -> GoalField:
        """The field to the view points of every ``category`` object on ``storey`` (made once per pair)."""
        key = (category, storey)
        if key not in self._category_fields:
            cells = [g.view_cells for g in self.object_goals(category) if g.storey == storey]
            if not cells:
                raise NavigationError(f"{self.scene.path}: no {category!r} object is seen from storey {storey}")
            self._category_fields[key] = self.geodesics.to_cells(storey, np.concatenate(cells))
        return self._category_fields[key]

    @classmethod
    def load(cls, path: str | Path, config: SimConfig = SimConfig()) -> World:
        return cls(load_scene(path, config.load), config)

    def refresh_tv(self, rng: np.random.Generator) -> np.ndarray | None:
        """New noise on the screen (called once per simulator step); returns it, or None without a screen."""
        if self.tv_texture is None:
            return None
        h, w = self.renderer.texture_shape(self.tv_texture)
        noise = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        self.renderer.set_texture(self.tv_texture, noise)
        return noise


@dataclass
class Agent:
    """An agent's episode state: where it is, which world, what it has seen."""

    world: int
    state: AgentState
    coverage: CoverageTracker
    start: np.ndarray
    steps: int = 0
    collisions: int = 0
    path: list[np.ndarray] = field(default_factory=list)


_VIEW_PARTS = ("rgb", "depth", "instance", "category")


class Simulator:
    """N agents over a list of worlds; every step renders all of them in one ray cast.

    With agents in several worlds, the worlds are placed side by side in one combined scene
    (its own Embree structure and renderer, rebuilt when a world is added), and each agent's
    camera is shifted by its world's offset; one world renders through its own renderer.
    """

    def __init__(self, worlds: list[World], num_agents: int, config: SimConfig = SimConfig(), seed: int | None = None):
        if not worlds:
            raise ConfigError("Simulator needs at least one world (scene)")
        if num_agents < 1:
            raise ConfigError(f"num_agents must be >= 1, got {num_agents}")
        self.worlds = worlds
        self.config = config
        self.num_agents = num_agents
        self.agents: list[Agent | None] = [None] * num_agents
        self._tv_rng = np.random.default_rng(seed)
        self._last_views: list[tuple | None] = [None] * num_agents  # per agent: (what it was of, its arrays)
        self._combined: tuple[int, Renderer, np.ndarray, np.ndarray] | None = (
            None  # worlds, renderer, shifts, materials
        )

    def _combined_renderer(self) -> tuple[Renderer, np.ndarray, np.ndarray]:
        if self._combined is None or self._combined[0] != len(self.worlds):
            scene, shifts, materials = combine_scenes([w.scene for w in self.worlds])
            renderer = Renderer(scene, RayCaster(scene.vertices, scene.faces), self.config.camera)
            for w, world in enumerate(self.worlds):  # the screens' current noise
                if world.tv_texture is not None:
                    renderer.set_texture(int(materials[w]) + world.tv_texture, world.renderer.texture(world.tv_texture))
            self._combined = (len(self.worlds), renderer, shifts, materials)
        return self._combined[1:]

    def reset_agent(
        self, i: int, world: int, rng: np.random.Generator, position=None, yaw: float | None = None
    ) -> Agent:
        """Start agent ``i``'s episode in ``world`` at ``position`` (sampled when None)."""
        w = self.worlds[world]
        if position is None:
            position = w.navmap.sample_navigable_point(rng)
        else:
            position = np.asarray(position, np.float64)
            if position.shape != (3,) or not np.isfinite(position).all():
                raise NavigationError(f"start position must be three finite numbers (x, y, z), got {position.tolist()}")
            if not w.navmap.is_navigable(position):
                raise NavigationError(
                    f"start {np.round(position, 3).tolist()} is off the navigable map of {w.scene.path}: "
                    "leave the position out to sample one, or pick a point from `eme-nav topdown`"
                )
        yaw = w.start_yaw(position, rng, self.config.start_clearance) if yaw is None else float(yaw) % 360.0
        storey = w.navmap.storey_of(position)
        tracker = CoverageTracker(1, w.frame, self.config.coverage)
        s = w.navmap.storeys[storey]
        tracker.reset(0, w.navmap.explorable_mask(position), s.navigable, s.height)
        agent = Agent(
            world=world,
            state=AgentState(position=position.copy(), yaw_deg=yaw, storey=storey),
            coverage=tracker,
            start=position.copy(),
        )
        agent.path.append(position.copy())
        self.agents[i] = agent
        return agent

    def move(self, actions: np.ndarray, agents: np.ndarray | None = None) -> list[StepResult]:
        """Apply one action per agent (batched per world); with ``agents``, only theirs (the others stand still)."""
        actions = np.asarray(actions).reshape(-1)
        results: list[StepResult | None] = [StepResult(False, 0.0, False)] * self.num_agents
        for w, idx in self._groups(agents).items():
            world = self.worlds[w]
            noise = world.refresh_tv(self._tv_rng)  # None exactly when the world has no screen
            screen = world.tv_texture
            if noise is not None and screen is not None and self._combined is not None and w < self._combined[0]:
                self._combined[1].set_texture(int(self._combined[3][w]) + screen, noise)
            res = world.mover.step_batch([self._agent(i).state for i in idx], actions[idx])
            for i, r in zip(idx, res):
                results[i] = r
                a = self._agent(i)
                a.steps += 1
                a.collisions += int(r.collided)
                a.path.append(a.state.position.copy())
        return [r for r in results if r is not None]  # every agent has a result: none is left None

    def observe(self, rgb: bool = True, semantic: bool = True, agents: np.ndarray | None = None) -> Views:
        """Render the views of ``agents`` (all by default) and update their coverage with them.

        An agent whose pose has not changed since its last view (a STOP, a blocked step) in a world without a
        Noisy-TV screen is not cast again: its view is the same, so it is copied from that one (a goal task's
        STOP-heavy early training would otherwise render every ending episode's last view twice). Rows of agents
        not asked for are left uninitialised.
        """
        groups = self._groups(agents)
        idx = np.concatenate(list(groups.values()))
        pos = np.stack([self._agent(i).state.position for i in idx])
        yaw = np.array([self._agent(i).state.yaw_deg for i in idx])
        keys = [self._view_key(i, rgb, semantic) for i in idx]
        cast = np.array([not self._is_last_view(i, key) for i, key in zip(idx, keys)])
        views = self._cast(idx[cast], pos[cast], yaw[cast], rgb, semantic) if cast.any() else None
        if views is not None and cast.all() and agents is None and np.array_equal(idx, np.arange(self.num_agents)):
            out = views
        else:
            h, w = self.config.camera.height, self.config.camera.width
            n = self.num_agents
            out = Views(
                rgb=np.empty((n, h, w, 3), np.uint8) if rgb else None,
                depth=np.empty((n, h, w), np.float32),
                instance=np.empty((n, h, w), np.int32) if semantic else None,
                category=np.empty((n, h, w), np.int32) if semantic else None,
            )
            for i in idx[~cast]:
                seen = self._last_views[i]
                assert seen is not None  # cast unless a view was kept
                for name, row in zip(_VIEW_PARTS, seen[1]):
                    if row is not None:
                        getattr(out, name)[i] = row
            if views is not None:
                for name in _VIEW_PARTS:
                    part = getattr(views, name)
                    if part is not None:
                        getattr(out, name)[idx[cast]] = part
        for k, i in enumerate(idx):
            self._agent(i).coverage.update(pos[k : k + 1], yaw[k : k + 1], out.depth[i : i + 1])
            if cast[k] and keys[k] is not None:  # a copy: the caller may write into the views it was given
                self._last_views[i] = (keys[k], tuple(None if (p := getattr(out, n)) is None else p[i].copy()
                                                      for n in _VIEW_PARTS))  # fmt: skip
        return out

    def view_kept(self, i: int, rgb: bool = True, semantic: bool = True) -> bool:
        """Whether agent ``i``'s view from its pose now is its last one (observing it needs no cast)."""
        return self._is_last_view(i, self._view_key(i, rgb, semantic))

    def _is_last_view(self, i: int | np.integer, key: tuple | None) -> bool:
        seen = self._last_views[i]
        return key is not None and seen is not None and seen[0] == key

    def _view_key(self, i: int | np.integer, rgb: bool, semantic: bool) -> tuple | None:
        """What agent ``i``'s view is a function of; None where the view changes on its own (a Noisy-TV screen)."""
        a = self._agent(i)
        if self.worlds[a.world].tv_faces.size:
            return None
        return (a.world, a.state.position.tobytes(), float(a.state.yaw_deg), rgb, semantic)

    def _cast(self, idx: np.ndarray, pos: np.ndarray, yaw: np.ndarray, rgb: bool, semantic: bool) -> Views:
        """The views of agents ``idx`` at ``pos``/``yaw``: one ray cast for all of them."""
        worlds = {self._agent(i).world for i in idx}
        if len(worlds) == 1:
            return self.worlds[worlds.pop()].renderer.render(pos, yaw, rgb=rgb, semantic=semantic)
        renderer, shifts, _ = self._combined_renderer()
        world = np.array([self._agent(i).world for i in idx])
        return renderer.render(pos + shifts[world], yaw, rgb=rgb, semantic=semantic)

    def screen_in_view(self, samples: int = 24) -> np.ndarray:
        """Per agent, the share of its view that shows the Noisy-TV screen (0 in worlds without one).

        A ``samples``-wide grid of rays over the camera's field of view, cast in the agent's own
        world: cheap next to the full render, and enough to tell an agent that keeps the screen
        in sight (the trap) from one that passes it by.
        """
        camera = self.config.camera
        coarse = replace(camera, width=samples, height=max(1, round(samples * camera.height / camera.width)))
        share = np.zeros(self.num_agents)
        for w, idx in self._groups().items():
            world = self.worlds[w]
            if world.tv_faces.size == 0:
                continue
            pos = np.stack([self._agent(i).state.position for i in idx])
            yaw = np.array([self._agent(i).state.yaw_deg for i in idx])
            face = world.caster.cast(world_rays(coarse, pos, yaw).reshape(-1, 6)).face.reshape(len(idx), -1)
            share[idx] = np.isin(face, world.tv_faces).mean(1)
        return share

    def _groups(self, agents: np.ndarray | None = None) -> dict[int, np.ndarray]:
        """Agent indices per world, so each world renders its agents in one call."""
        if any(a is None for a in self.agents):
            missing = [i for i, a in enumerate(self.agents) if a is None]
            raise RuntimeError(f"agents {missing} were never reset")
        idx = np.arange(self.num_agents) if agents is None else np.asarray(agents).reshape(-1)
        worlds = np.array([self._agent(i).world for i in idx])
        return {int(w): idx[worlds == w] for w in np.unique(worlds)}

    def _agent(self, i: int | np.integer) -> Agent:
        """Agent ``i``, which must have been reset."""
        agent = self.agents[i]
        if agent is None:
            raise RuntimeError(f"agent {i} was never reset")
        return agent
