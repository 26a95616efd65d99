"""Rerun recordings of episodes: several methods and episodes of one scene in one ``.rrd`` file.

Each method runs through :func:`eme_nav.training.evaluate.evaluate` (the same loop, seeds and
starts as ``eme-nav eval``; the same seed gives every method the same start poses), with a
:class:`RerunObserver` logging every step. The file is written without a viewer and renamed
into place when complete. Entity paths, the blueprint and measured sizes: ``docs/viewing.md``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import torch

from eme_nav.bonus.base import Bonus
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError
from eme_nav.records import to_json
from eme_nav.render.renderer import Renderer
from eme_nav.rl.encoder import EncoderConfig, decode_observations, pack_observations
from eme_nav.rl.hardware import Hardware
from eme_nav.rl.storage import Transitions
from eme_nav.scene.catalog import list_scenes
from eme_nav.training.config import EvalSettings
from eme_nav.training.evaluate import PolicyAgent, evaluate, make_agent
from eme_nav.training.train import encoder_config
from eme_nav.viz import rerun_log as rl
from eme_nav.viz.recording_config import RecordConfig
from eme_nav.viz.topdown import topdown_image

TIMELINE = "step"
_COLLISION_COLOR = (220, 40, 40)
_GOAL_COLOR = (240, 180, 20)  # gold, as on the maps: the goal or its view points


@dataclass
class _Stream:
    """One output file: its stream, where it is being written, and what the blueprint must show."""

    rec: rr.RecordingStream
    tmp: Path
    path: Path
    runs: list[str] = field(default_factory=list)
    plots: list[str] = field(default_factory=lambda: ["coverage", "explored_m2"])
    bounds: tuple[np.ndarray, np.ndarray] | None = None  # of the scene, for the 3D view's eye


class Recording:
    """One ``.rrd`` per scene (``out`` itself for one scene, ``{stem}_{scene}.rrd`` for several).

    Use as a context manager: on success the blueprint is sent and each file renamed into
    place; on an error the partial files are removed.
    """

    def __init__(self, out: str | Path, config: RecordConfig = RecordConfig(), per_scene: bool = False):
        self.out = Path(out)
        if self.out.suffix != ".rrd":
            raise ConfigError(f"recording path {self.out} must end in .rrd (e.g. --out run.rrd)")
        self.config = config
        self.per_scene = per_scene
        self._streams: dict[Path, _Stream] = {}
        self._labels: set[str] = set()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        for s in self._streams.values():
            s.rec.disconnect()
            s.tmp.unlink(missing_ok=True)

    def stream(self, scene: Path) -> _Stream:
        if scene not in self._streams:
            path = self.out.with_stem(f"{self.out.stem}_{scene.parent.name}") if self.per_scene else self.out
            path.parent.mkdir(parents=True, exist_ok=True)
            rec = rr.RecordingStream("eme_nav", recording_id=f"eme_nav-{path.stem}")
            tmp = path.with_name(path.name + ".tmp")
            rec.save(tmp)
            self._streams[scene] = _Stream(rec, tmp, path)
        return self._streams[scene]

    def observer(
        self,
        label: str,
        bonus: Bonus | None = None,
        encoder: EncoderConfig | None = None,
        agent: PolicyAgent | None = None,
    ) -> RerunObserver:
        """An observer logging one method under ``label`` (letters, digits, ``-``, ``_``; unique);
        with a ``bonus``, ``agent`` is the policy whose action distribution it needs (EME's ζ)."""
        if not re.fullmatch(r"[A-Za-z0-9_-]+", label):
            raise ConfigError(f"--label {label!r}: use letters, digits, '-' and '_' only (it becomes an entity path)")
        if label in self._labels:
            raise ConfigError(f"--label {label!r} is used twice: give each method its own --label")
        self._labels.add(label)
        return RerunObserver(self, label, bonus, encoder, agent)

    def close(self) -> list[Path]:
        """Send each file's blueprint, finish writing and move it into place; returns the paths."""
        paths = []
        for s in self._streams.values():
            if s.bounds is None:  # set by the first observer's begin(), which is what makes a stream
                raise RuntimeError(f"recording {s.path}: no episode was begun, so the scene bounds are unknown")
            s.rec.send_blueprint(rl.blueprint(s.runs, s.plots, s.bounds))
            s.rec.flush()
            s.rec.disconnect()
            os.replace(s.tmp, s.path)
            paths.append(s.path)
        return paths

    @property
    def paths(self) -> list[Path]:
        """The files this recording writes (complete once the ``with`` block has left)."""
        return [s.path for s in self._streams.values()]


class RerunObserver:
    """Logs one method's episodes of a scene (the agents of one vector env) step by step."""

    def __init__(
        self,
        recording: Recording,
        label: str,
        bonus: Bonus | None,
        encoder: EncoderConfig | None,
        agent: PolicyAgent | None = None,
    ):
        self.recording, self.label, self.bonus, self.encoder, self.agent = recording, label, bonus, encoder, agent
        self.config = recording.config

    def begin(self, scene: Path, env: ExploreVectorEnv, obs: dict[str, np.ndarray], info: dict) -> None:
        cfg = self.config
        self.s = self.recording.stream(scene)
        rec = self.s.rec
        sim, first = env.core.sim, env.core.agent(0)
        self.world = sim.worlds[first.world]
        if self.s.bounds is None:
            floor = self.world.navmap.storeys[first.state.storey].floor_height
            rl.log_scene(rec, self.world.scene, floor, cfg.mesh)
            rl.log_categories(rec, self.world.scene.category_names)
            lo, hi = self.world.scene.bounds  # (2, 3): the min and max corners
            self.s.bounds = (lo, hi)
        camera = replace(env.config.sim.camera, width=cfg.resolution, height=cfg.resolution)
        self.renderer = (
            self.world.renderer
            if camera == env.config.sim.camera
            else Renderer(self.world.scene, self.world.caster, camera)
        )
        self.runs = [f"{self.label}/ep{i}" for i in range(env.num_envs)]
        self.colors = [rl.method_color(len(self.s.runs) + i) for i in range(env.num_envs)]  # its path and curves
        for run, color in zip(self.runs, self.colors):
            rl.log_camera(rec, f"world/{run}/agent", camera)
            for plot in ("coverage", "explored_m2"):
                rl.series_name(rec, f"plots/{plot}/{run}", run, color)
        self.s.runs += self.runs
        self._log_goals(env)
        self.collisions: list[list[np.ndarray]] = [[] for _ in self.runs]
        self.t = 0
        # the bonus's inputs (uint8: small)
        self.x: list[torch.Tensor] = []
        self.poses: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.logits: list[torch.Tensor] = []
        self._keep(obs)
        self._log(env, info)

    def _log_goals(self, env: ExploreVectorEnv) -> None:
        """On a goal task, each episode's goal in the 3D view: the position, or the category's view points."""
        nav = self.world.navmap
        for i, (run, goal) in enumerate(zip(self.runs, env.core.goals)):
            if goal is None:
                continue
            if goal.goal is not None:
                points = goal.goal[None]
            else:
                cells = goal.field.goal_cells
                heights = nav.storeys[goal.field.storey].height[cells[:, 0], cells[:, 1]]
                points = np.column_stack([nav.cell_to_world(cells), heights])
            rl.log_points(self.s.rec, f"world/{run}/goal", points, _GOAL_COLOR)
            for plot in ("distance_to_goal", "success"):
                rl.series_name(self.s.rec, f"plots/{plot}/{run}", run, self.colors[i])

    def step(self, env: ExploreVectorEnv, actions: np.ndarray, obs: dict[str, np.ndarray], info: dict) -> None:
        self.t += 1
        self._keep(obs, actions)
        self._log(env, info)

    def _keep(self, obs: dict[str, np.ndarray], actions: np.ndarray | None = None) -> None:
        if self.bonus is None:
            return
        self.x.append(pack_observations(obs, self._encoder()))
        self.poses.append(obs["pose"])
        if actions is not None:
            self.actions.append(np.asarray(actions))
            if self.agent is not None:  # the distribution those actions were drawn from
                self.logits.append(self.agent.last_logits)

    def _encoder(self) -> EncoderConfig:
        """The encoder config the bonus's inputs are packed with (given with every bonus)."""
        if self.encoder is None:
            raise ConfigError(f"observer {self.label!r}: a bonus needs its checkpoint's encoder config (encoder=...)")
        return self.encoder

    def _log(self, env: ExploreVectorEnv, info: dict) -> None:
        cfg, rec, t = self.config, self.s.rec, self.t
        last = t == env.config.episode_steps or bool(env.ended.all())  # a goal task's episodes may all have ended
        rec.set_time(TIMELINE, sequence=t)
        agents = [env.core.agent(i) for i in range(len(env.core.sim.agents))]
        for i, (run, a) in enumerate(zip(self.runs, agents)):
            rl.log_pose(rec, f"world/{run}/agent", a.state.position, a.state.yaw_deg)
            rl.log_path(rec, f"world/{run}/trajectory", np.array(a.path), self.colors[i])
            if t > 0 and info["collision"][i]:
                self.collisions[i].append(a.state.position.copy())
                rl.log_points(rec, f"world/{run}/collisions", np.array(self.collisions[i]), _COLLISION_COLOR)
            rec.log(f"plots/coverage/{run}", rr.Scalars(float(info["coverage"][i])))
            rec.log(f"plots/explored_m2/{run}", rr.Scalars(float(info["explored_m2"][i])))
            if "distance_to_goal" in info:  # a goal task: how far, and whether it has succeeded
                rec.log(f"plots/distance_to_goal/{run}", rr.Scalars(float(info["distance_to_goal"][i])))
                rec.log(f"plots/success/{run}", rr.Scalars(float(info["success"][i])))
        if t % cfg.every == 0 or last:
            if (
                self.world.tv_texture is not None and self.renderer is not self.world.renderer
            ):  # the screen's current noise
                self.renderer.set_texture(self.world.tv_texture, self.world.renderer.texture(self.world.tv_texture))
            views = self.renderer.render(
                np.stack([a.state.position for a in agents]),
                np.array([a.state.yaw_deg for a in agents]),
                rgb=True,
                semantic=True,
            )
            for i, run in enumerate(self.runs):
                rl.log_views(rec, f"world/{run}/agent", views, i, cfg.jpeg_quality)
        if t % cfg.map_every == 0 or last:
            nav = self.world.navmap
            for run, a in zip(self.runs, agents):
                image = topdown_image(
                    nav,
                    a.state.storey,
                    a.coverage.explored(0),
                    np.array(a.path),
                    nav.explorable_mask(a.start),
                    max_pixels=cfg.map_pixels,
                )
                rl.log_png(rec, f"map/{run}", image)

    def end(self, env: ExploreVectorEnv) -> None:
        """The bonus and its factors for every transition, one episode at a time (fresh episodic counts)."""
        if self.bonus is None or not self.actions:
            return
        device = next(self.bonus.parameters()).device
        packed = torch.stack(self.x)  # (T+1, N, H, W, P)
        x = decode_observations(packed.to(device), self._encoder()).view(*packed.shape[:2], -1, *packed.shape[2:4])
        poses = torch.as_tensor(np.stack(self.poses))
        actions = torch.as_tensor(np.stack(self.actions), dtype=torch.long, device=device)
        logits = torch.stack(self.logits).to(device) if self.logits else None
        steps = np.arange(1, len(actions) + 1)  # b_{t+1} belongs to the step that reached s_{t+1}
        rec = self.s.rec
        for i, run in enumerate(self.runs):
            T = len(actions)
            batch = Transitions(
                x=x[:-1, i : i + 1],
                next_x=x[1:, i : i + 1],
                actions=actions[:, i : i + 1],
                rewards=torch.zeros(T, 1, device=device),
                dones=torch.as_tensor(np.arange(T) == T - 1, device=device).unsqueeze(1),
                episode_start=torch.as_tensor(np.arange(T) == 0, device=device).unsqueeze(1),
                poses=poses[:-1, i : i + 1],
                next_poses=poses[1:, i : i + 1],
                logits=None if logits is None else logits[:, i : i + 1],
                terminated=torch.zeros(T, 1, dtype=torch.bool, device=device),
            )
            color = self.colors[i]
            for name, values in self.bonus.terms(batch).items():
                plot = name if name == "bonus" else f"bonus_{name}"
                if plot not in self.s.plots:
                    self.s.plots.append(plot)
                rl.series_name(rec, f"plots/{plot}/{run}", run, color)
                rec.send_columns(
                    f"plots/{plot}/{run}",
                    indexes=[rr.TimeColumn(TIMELINE, sequence=steps)],
                    columns=rr.Scalars.columns(scalars=values[:, 0].double().cpu().numpy()),
                )
        self.x, self.poses, self.actions, self.logits = [], [], [], []


def record(
    methods: list[tuple[str, str]],
    settings: EvalSettings,
    out: str | Path,
    labels: list[str] | None = None,
    config: RecordConfig = RecordConfig(),
    progress: bool = True,
    hardware: Hardware = Hardware(),
) -> dict:
    """Record every method's ``settings.episodes`` episodes of the scene ``settings.scenes`` into ``out``;
    returns a summary.

    ``methods`` are ``("checkpoint", path)`` or ``("agent", name)`` pairs in order; ``labels``
    name them in the recording (default: the checkpoint's bonus, or the agent's name).
    """
    if not methods:
        raise ConfigError("give at least one --checkpoint CKPT or --agent random|frontier to record")
    if labels and len(labels) != len(methods):
        raise ConfigError(
            f"{len(labels)} --label for {len(methods)} methods: give one --label per --checkpoint/--agent, in order"
        )
    paths = list_scenes(settings.scenes, settings.data_root)
    if len(paths) != 1:
        raise ConfigError(
            f"--scene {settings.scenes} holds {len(paths)} scenes: record one scene (a scene folder or mesh file)"
        )
    settings = replace(settings, scenes=str(paths[0]))
    agents = [
        make_agent(value if kind == "checkpoint" else None, value if kind == "agent" else None, hardware, settings.task)
        for kind, value in methods
    ]
    if labels is None:
        labels = [
            a.config.bonus.name if isinstance(a, PolicyAgent) else value for (a, _), (_, value) in zip(agents, methods)
        ]
        labels = [lab if labels.count(lab) == 1 else f"{lab}{labels[:k].count(lab)}" for k, lab in enumerate(labels)]
    summary: dict[str, Any] = {"methods": {}}
    with Recording(out, config) as recording:
        for (agent, env_config), label in zip(agents, labels):
            bonus, encoder = None, None
            if isinstance(agent, PolicyAgent):
                bonus, encoder = agent.bonus(), encoder_config(agent.config)
            else:  # reference agents act on any resolution: run them at the recorded one (no second cast)
                camera = replace(env_config.sim.camera, width=config.resolution, height=config.resolution)
                env_config = replace(env_config, sim=replace(env_config.sim, camera=camera))
            observer = recording.observer(label, bonus, encoder, agent if bonus is not None else None)
            result = evaluate(agent, settings, env_config, progress=progress, observer=observer)
            summary["methods"][label] = to_json(result.overall)
    summary["path"] = str(Path(out))
    summary["bytes"] = Path(out).stat().st_size
    return summary
