"""Coverage of an agent — a trained checkpoint or a reference agent — on scenes it has not seen.

Every scene gets ``episodes`` simultaneous episodes (one vector env of that many agents, no
auto-reset, so each agent's path and explored map are still there to be drawn at the end).
An optional :class:`EpisodeObserver` sees every step (the Rerun recorder is one), so recording
reuses this loop rather than a copy of it.
"""

from __future__ import annotations

import pickle
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from eme_nav.agents import agents_for
from eme_nav.bonus.base import Bonus
from eme_nav.bonus.registry import make_bonus
from eme_nav.env.core import EnvConfig
from eme_nav.env.tasks import TaskConfig, check_reward, draw_episode
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError, NavigationError, SceneError
from eme_nav.rl.encoder import decode_observations, goal_input, pack_observations
from eme_nav.rl.hardware import Hardware, place, torch_threads
from eme_nav.scene.catalog import list_scenes
from eme_nav.scene.datasets import scene_id
from eme_nav.scene.episodes import NavEpisode, read_episodes
from eme_nav.sim.agent import ACTIONS
from eme_nav.sim.simulator import Agent
from eme_nav.training.config import EvalSettings, TrainConfig
from eme_nav.training.results import Episode, EvalResult, UnnavigableStart, UnusableEpisode
from eme_nav.training.run_folder import load_checkpoint, write_json_atomic
from eme_nav.training.train import bonus_spec, build_policy, encoder_config
from eme_nav.viz.plots import plot_curves, save_figure
from eme_nav.viz.sheets import contact_sheet
from eme_nav.viz.topdown import map_figure, write_png


class SavedConfigError(ConfigError):
    """A checkpoint whose saved settings this version cannot read (a setting it does not know)."""


def _saved_config(data: dict, path: Path) -> TrainConfig:
    """The settings a checkpoint was trained with (the flat layout of older runs is migrated)."""
    try:
        return TrainConfig.from_json(data, f"{path}'s config")
    except ConfigError as exc:  # named by the file, not by a flag the user did not type
        reason = str(exc) if str(path) in str(exc) else f"{path}'s config: {exc}"
        raise SavedConfigError(f"{reason} (the settings it was trained with)") from exc


class PolicyAgent:
    """A trained checkpoint acting through the reference agents' interface (actions sampled).

    It runs on ``hardware``'s device and precision whatever the checkpoint was trained on (a
    CUDA-trained checkpoint evaluates on a machine without a GPU)."""

    def __init__(self, checkpoint: str | Path, hardware: Hardware = Hardware()):
        path = Path(checkpoint)
        if path.is_dir() and (path / "ckpt.pt").is_file():  # a run's folder
            path = path / "ckpt.pt"
        if not path.is_file():
            raise ConfigError(
                f"checkpoint not found: {path} (train one with `eme-nav train ... --out RUN`; it is RUN/ckpt.pt)"
            )
        self.device = hardware.torch_device()
        self.hardware = hardware
        try:
            state = load_checkpoint(path)
            if not isinstance(state, dict):
                raise TypeError(f"it holds a {type(state).__name__}, not a checkpoint's dictionary")
            self.config = _saved_config(state["config"], path)
            self.num_actions = int(state["num_actions"])
            self.policy = place(build_policy(self.config, self.num_actions), self.device, hardware.precision)
            self.policy.load_state_dict(state["policy"])
            self._bonus_state = state["bonus"]
        except SavedConfigError:
            raise
        except (
            KeyError,
            RuntimeError,
            EOFError,
            ValueError,
            TypeError,
            IndexError,
            AttributeError,
            pickle.UnpicklingError,
        ) as exc:
            reason = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
            raise ConfigError(
                f"{path} is not an eme-nav checkpoint ({reason}); pass a run's RUN/ckpt.pt from "
                "`eme-nav train --out RUN`"
            ) from exc
        self.path = path
        self.policy.eval()
        self.steps = int(state["global_step"])
        self._encoder = encoder_config(self.config)

    def reset(self, env: ExploreVectorEnv, seed: int | None = None) -> None:
        self._generator = torch.Generator().manual_seed(0 if seed is None else seed)
        self._hidden = self.policy.initial_hidden(env.num_envs)
        self._start = torch.ones(env.num_envs, dtype=torch.bool)

    @property
    def bonus_state(self) -> dict:
        """The run's trained bonus's ``state_dict``."""
        return self._bonus_state

    def bonus(self) -> Bonus | None:
        """The run's trained bonus for one env (fresh episodic state), or None for plain PPO."""
        if self.config.bonus.name == "none":
            return None
        bonus = place(
            make_bonus(self.config.bonus.name, bonus_spec(self.config, self.num_actions, 1)),
            self.device,
            self.hardware.precision,
        )
        try:
            bonus.load_state_dict(self._bonus_state)
        except (KeyError, RuntimeError) as exc:
            raise ConfigError(
                f"{self.path}: its bonus state does not fit the {self.config.bonus.name!r} bonus ({exc})"
            ) from exc
        return bonus.eval()

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], info: dict) -> np.ndarray:
        x = decode_observations(pack_observations(obs, self._encoder).to(self.device), self._encoder)
        goal = goal_input(obs) if self.policy.goal_size else None  # its own task's goal: it was trained on it
        goal = None if goal is None else goal.to(self.device)
        action, _, _, self.last_logits, self._hidden = self.policy.act(
            x, self._hidden, self._start, self._generator, goal
        )
        self._start = torch.zeros_like(self._start)
        return action.numpy()


class EpisodeObserver(Protocol):
    """Sees a scene's episodes as :func:`evaluate` runs them (all agents of the vector env at once)."""

    def begin(self, scene: Path, env: ExploreVectorEnv, obs: dict[str, np.ndarray], info: dict) -> None:
        """After ``env.reset``: the first views (step 0)."""

    def step(self, env: ExploreVectorEnv, actions: np.ndarray, obs: dict[str, np.ndarray], info: dict) -> None:
        """After every ``env.step(actions)``."""

    def end(self, env: ExploreVectorEnv) -> None:
        """After the scene's last step."""


def make_agent(
    checkpoint: str | Path | None, agent: str | None, hardware: Hardware = Hardware(), task: str = "explore"
):
    """The agent to evaluate and the env config it needs (a checkpoint fixes the resolution)."""
    agents = agents_for(task)
    if (checkpoint is None) == (agent is None):
        raise ConfigError(f"give exactly one of --checkpoint CKPT or --agent {'|'.join(agents)}")
    if checkpoint is not None:
        policy = PolicyAgent(checkpoint, hardware)
        return policy, policy.config.env_config()
    if agent not in agents:
        raise ConfigError(f"--agent {agent!r} does not run on the {task} task: choose one of {', '.join(agents)}")
    return agents[agent](), TrainConfig().env_config()


def evaluate(
    agent,
    settings: EvalSettings,
    env_config: EnvConfig,
    out: str | Path | None = None,
    progress: bool = True,
    observer: EpisodeObserver | None = None,
    sheet_every: int = 50,
) -> EvalResult:
    """Per-scene and overall coverage ratio and explored m² (mean ± std over episodes), as an :class:`EvalResult`.

    ``settings.noisy_tv`` puts the Noisy-TV screen in every scene (and counts the steps it is in
    sight); without it the scenes are clean, also for a policy trained with the screen on.
    With ``out``: ``eval.json``; per episode a top-down map (``maps/``) and a contact sheet of
    every ``sheet_every``-th RGB frame (``sheets/``); per scene a coverage-over-time plot
    (``coverage/``).

    ``settings.episodes_file`` (habitat's episodes, :func:`eme_nav.scene.episodes.read_episodes`)
    replaces the sampled starts: every start on one of the scenes is an episode, or each scene's first
    ``settings.first_episodes`` (``settings.episodes`` is then unused; scenes without any are listed under
    ``scenes_without_episodes``); a start off the navigable map is listed under
    ``unnavigable_starts``, not moved.
    """
    if sheet_every < 1:
        raise ConfigError(f"sheet_every must be >= 1, got {sheet_every}")
    starts = read_episodes(settings.episodes_file) if settings.episodes_file else None  # before any scene loads
    if starts is not None and settings.first_episodes is not None:
        starts = first_per_scene(starts, settings.first_episodes)
    threads = agent.hardware.rollout_threads if isinstance(agent, PolicyAgent) else 1
    with torch_threads(threads):  # the policy acts between ray casts, as in a training rollout
        return _evaluate(agent, settings, env_config, out, progress, observer, sheet_every, starts)


def first_per_scene(episodes: list[NavEpisode], n: int) -> list[NavEpisode]:
    """Each scene's first ``n`` episodes, in the file's order."""
    seen: dict[str, int] = {}
    kept = []
    for e in episodes:
        seen[e.scene] = seen.get(e.scene, 0) + 1
        if seen[e.scene] <= n:
            kept.append(e)
    return kept


def _scene_env(
    scene: Path,
    episodes: int,
    env_config: EnvConfig,
    starts: list[NavEpisode] | None,
    unnavigable: list[UnnavigableStart],
    unusable: list[UnusableEpisode],
) -> tuple[ExploreVectorEnv | None, dict | None]:
    """The scene's env and its reset options: ``episodes`` sampled starts (and goals), or the navigable ones
    of ``starts`` (the others go to ``unnavigable``), and on a goal task those whose goal runs here (the others
    go to ``unusable``)."""
    if starts is None:
        return ExploreVectorEnv(episodes, scene, env_config, autoreset=False), None
    env = ExploreVectorEnv(len(starts), scene, env_config, autoreset=False)
    world = env.core.world(0)
    if world.scene.up_axis != "z" or world.scene.unit_scale != 1.0:
        raise SceneError(
            f"{scene} was loaded {world.scene.up_axis}-up at scale {world.scene.unit_scale:g}, but habitat's "
            "episode starts are in the Z-up metre frame of MP3D/Gibson/HM3D meshes: the loader guessed its axes "
            "because no navmesh of its name lies beside it: keep the download's {id}.navmesh (or HM3D's "
            "{id}.basis.navmesh) beside the mesh, so it is read as habitat's Z-up metres"
        )
    good = [s for s in starts if world.navmap.is_navigable(np.array(s.position))]
    unnavigable += [
        UnnavigableStart(episode_id=s.episode_id, scene=s.scene, position=list(s.position))
        for s in starts
        if s not in good
    ]
    options = [_episode_options(s, env_config.task) for s in good]
    if env_config.task.goal:  # its goal is checked before any episode runs
        fine = []
        for s, o in zip(good, options):
            try:
                draw_episode(world, env_config.task, np.random.default_rng(0), o)
                fine.append((s, o))
            except NavigationError as exc:
                unusable.append(UnusableEpisode(episode_id=s.episode_id, scene=s.scene, reason=str(exc)))
        good, options = [s for s, _ in fine], [o for _, o in fine]
    if not good:
        return None, None
    if len(good) < len(starts):  # one env per start that runs, on the world already loaded
        probe, env = env, ExploreVectorEnv(len(good), scene, env_config, autoreset=False)
        env.core.share_worlds(probe.core)
    return env, {"starts": options}


def _episode_options(e: NavEpisode, task: TaskConfig) -> dict:
    """The reset options of an episode of the file: its start and, on a goal task, its goal."""
    options: dict = {"position": e.position, "yaw": e.yaw_deg, "episode_id": e.episode_id}
    if task.name == "pointgoal":
        if e.goal is None:
            raise ConfigError(f"episode {e.episode_id} of {e.scene} has no PointNav goal: give a PointNav episode file")
        options["goal"] = e.goal
    elif task.name == "objectgoal":
        if e.object_category is None:
            raise ConfigError(
                f"episode {e.episode_id} of {e.scene} has no object_category: give an ObjectNav episode file"
            )
        options["object_category"] = e.object_category
        views = [v for o in e.objects for v in o.view_points]
        options["view_points"] = views if views else None  # none in the file: the scene's own view points
    return options


def _eval_env_config(env_config: EnvConfig, settings: EvalSettings) -> EnvConfig:
    """``env_config`` with the episode length and task asked for, and the screen on exactly when asked, whatever
    the checkpoint was trained with (on ObjectGoal with the semantic view, the frontier agent's detector)."""
    env_config = replace(env_config, episode_steps=settings.episode_steps)
    env_config = replace(env_config, sim=replace(env_config.sim, noisy_tv=settings.noisy_tv))
    if env_config.task.name != settings.task:
        task = TaskConfig(settings.task)
        try:
            check_reward(task, env_config.reward)
            reward = env_config.reward
        except ConfigError:  # the run's reward is not the task's: evaluation measures, it does not reward
            reward = "none"
        env_config = replace(env_config, task=task, reward=reward)
    return replace(env_config, semantic=env_config.semantic or settings.task == "objectgoal")


def _starts_by_scene(
    starts: list[NavEpisode], paths: list[Path], scenes
) -> tuple[dict[str, list[NavEpisode]], list[str], dict[str, int]]:
    """Habitat's episode starts grouped by scene id, the scenes of ``paths`` without any, and how many starts lie
    on scenes outside ``paths`` (announced, not run); an error when none lies on one of ``paths``."""
    by_scene: dict[str, list[NavEpisode]] = {}
    for s in starts:
        by_scene.setdefault(s.scene, []).append(s)
    ours = {scene_id(p) for p in paths}
    if not ours & set(by_scene):
        raise SceneError(
            f"none of the {len(starts)} episode starts is on one of the {len(paths)} scenes of {scenes!r} "
            f"(the file names {', '.join(sorted(by_scene)[:3])}...): give the split the episode file is for"
        )
    without = [str(p) for p in paths if scene_id(p) not in by_scene]
    elsewhere = {name: len(v) for name, v in sorted(by_scene.items()) if name not in ours}
    if elsewhere:
        tqdm.write(
            f"eval: {sum(elsewhere.values())} of the {len(starts)} episode starts are on scenes outside "
            f"{scenes!r} ({', '.join(list(elsewhere)[:3])}{'...' if len(elsewhere) > 3 else ''}): not run",
            file=sys.stderr,  # beside --json's output, not in it
        )
    return by_scene, without, elsewhere


@dataclass
class _SceneRun:
    """What one scene's episodes left behind, for its :class:`Episode` records and figures."""

    agents: list[Agent]
    info: dict  # the last step's
    curves: np.ndarray  # (agents, steps + 1): coverage after the first view and after every step
    frames: list[tuple[int, np.ndarray]]  # (step, every agent's RGB view) for the contact sheets
    taken: np.ndarray  # (agents, actions): how often each agent took each action
    screen_steps: np.ndarray  # per agent: steps with the Noisy-TV screen in sight
    goals: list  # per agent: its goal state on a goal task (None on exploration)


def _run_episodes(
    agent,
    scene: Path,
    env: ExploreVectorEnv,
    options: dict | None,
    seed: int,
    episode_steps: int,
    noisy_tv: bool,
    observer: EpisodeObserver | None,
    frame_every: int | None,
    bar: tqdm,
) -> _SceneRun:
    """Run every agent of ``env`` for ``episode_steps`` steps, keeping every ``frame_every``-th view (and the last)."""
    obs, info = env.reset(seed=seed, options=options)
    agent.reset(env, seed)
    if observer is not None:
        observer.begin(scene, env, obs, info)
    curves = [info["coverage"]]
    frames = [(0, obs["rgb"])]
    agents = [a for a in env.core.sim.agents if a is not None]  # every one of them, after env.reset
    taken = np.zeros((len(agents), len(ACTIONS)), np.int64)
    screen_steps = np.zeros(len(agents), np.int64)
    for t in range(1, episode_steps + 1):
        actions = agent.act(obs, info)
        before = np.array([a.steps for a in agents])
        obs, _, _, _, info = env.step(actions)
        moved = np.array([a.steps for a in agents]) > before  # agents whose episode had not ended
        np.add.at(taken, (np.flatnonzero(moved), np.asarray(actions)[moved]), 1)
        if noisy_tv:
            screen_steps += moved & (env.core.sim.screen_in_view() > 0)
        if observer is not None:
            observer.step(env, actions, obs, info)
        curves.append(info["coverage"])
        last = t == episode_steps or env.ended.all()  # on a goal task every agent may have stopped early
        if frame_every is not None and (t % frame_every == 0 or last):
            frames.append((t, obs["rgb"]))
        bar.update()
        if last:
            bar.update(episode_steps - t)
            break
    if observer is not None:
        observer.end(env)
    return _SceneRun(agents, info, np.stack(curves, 1), frames, taken, screen_steps, list(env.core.goals))


def _scene_episodes(scene: Path, run: _SceneRun, noisy_tv: bool, options: dict | None) -> list[Episode]:
    """One record per agent of the scene's run (``options``' starts name the habitat episodes)."""
    info = run.info
    return [
        Episode(
            scene=str(scene),
            index=i,
            coverage=float(info["coverage"][i]),
            explored_m2=float(info["explored_m2"][i]),
            explorable_m2=float(info["explorable_m2"][i]),
            steps=a.steps,
            collisions=a.collisions,
            actions={name: int(run.taken[i, k]) for name, k in ACTIONS.items()},
            curve=[round(float(c), 4) for c in run.curves[i]],
            screen_in_view=round(run.screen_steps[i] / max(1, a.steps), 4) if noisy_tv else None,
            episode_id=options["starts"][i]["episode_id"] if options else None,
            **_navigation(run, i),
        )
        for i, a in enumerate(run.agents)
    ]


def _navigation(run: _SceneRun, i: int) -> dict:
    """Episode ``i``'s navigation measurements at its end (nothing on exploration)."""
    goal = run.goals[i]
    if goal is None:
        return {}
    info = run.info
    where = goal.category if goal.category is not None else ", ".join(f"{c:.2f}" for c in goal.goal)
    return {
        "success": float(info["success"][i]),
        **{k: round(float(info[k][i]), 4) for k in ("spl", "soft_spl", "distance_to_goal", "path_length")},
        "shortest_path": round(goal.start_distance, 4),
        "goal": where,
    }


def _write_scene_figures(out: Path, scene: Path, env: ExploreVectorEnv, run: _SceneRun) -> None:
    """The scene's coverage-over-time plot; per episode its top-down map and contact sheet."""
    name = scene_id(scene)
    plot_curves(
        {f"episode {i}": c for i, c in enumerate(run.curves)},
        out / "coverage" / f"{name}.png",
        "step",
        "coverage ratio",
        f"coverage on {name}",
    )
    for i, a in enumerate(run.agents):
        nav = env.core.sim.worlds[a.world].navmap
        goal = run.goals[i]
        marks: dict = {}
        if goal is not None:
            outcome = _outcome(run.info, i)
            shortest = nav.cell_to_world(goal.full_field().path(nav, a.start))
            target = goal.goal[None] if goal.goal is not None else nav.cell_to_world(goal.field.goal_cells)
            label = "goal" if goal.goal is not None else f"goal: {goal.category} in view"
            marks = dict(goal=target, goal_label=label, shortest=shortest, outcome=outcome)
        save_figure(
            map_figure(
                nav,
                a.state.storey,
                f"{name}, episode {i}",
                a.coverage.explored(0),
                np.array(a.path),
                nav.explorable_mask(a.start),
                **marks,
            ),
            out / "maps" / f"{name}_ep{i}.png",
        )
        titles = [f"step {t}" for t, _ in run.frames]
        if goal is not None:
            titles[-1] = f"step {run.frames[-1][0]}: {_outcome(run.info, i)}"
        sheet = contact_sheet([f[i] for _, f in run.frames], titles)
        write_png(out / "sheets" / f"{name}_ep{i}.png", sheet)


def _outcome(info: dict, i: int) -> str:
    """A goal episode's end in words: success and SPL, or how far from the goal it ended."""
    if info["success"][i]:
        return f"success, SPL {info['spl'][i]:.2f}"
    return f"failure, {info['distance_to_goal'][i]:.1f} m from the goal"


def _evaluate(
    agent,
    settings: EvalSettings,
    env_config: EnvConfig,
    out: str | Path | None,
    progress: bool,
    observer: EpisodeObserver | None,
    sheet_every: int,
    starts: list[NavEpisode] | None,
) -> EvalResult:
    env_config = _eval_env_config(env_config, settings)
    episode_steps, episodes, noisy_tv, seed, scenes = (
        settings.episode_steps,
        settings.episodes,
        settings.noisy_tv,
        settings.seed,
        settings.scenes,
    )
    paths = list_scenes(scenes, settings.data_root)
    by_scene: dict[str, list[NavEpisode]] = {}  # empty without starts: every scene samples its own
    if starts is not None:
        by_scene, without, elsewhere = _starts_by_scene(starts, paths, scenes)
        paths = [p for p in paths if scene_id(p) in by_scene]
    unnavigable: list[UnnavigableStart] = []
    unusable: list[UnusableEpisode] = []
    out = Path(out) if out is not None else None
    episodes_out: list[Episode] = []
    bar = tqdm(total=len(paths) * episode_steps, unit="step", desc="eval", disable=not progress)
    for k, scene in enumerate(paths):
        env, options = _scene_env(scene, episodes, env_config, by_scene.get(scene_id(scene)), unnavigable, unusable)
        if env is None:
            bar.update(episode_steps)
            continue
        frame_every = sheet_every if out is not None else None
        run = _run_episodes(agent, scene, env, options, seed + k, episode_steps, noisy_tv, observer, frame_every, bar)
        episodes_out += _scene_episodes(scene, run, noisy_tv, options)
        if out is not None:
            _write_scene_figures(out, scene, env, run)
    bar.close()
    if not episodes_out and unusable:  # every goal of the file is one this scene cannot run
        raise SceneError(
            f"none of the {len(starts or [])} episodes of {settings.episodes_file} has a goal that runs on these "
            f"scenes: episode {unusable[0].episode_id} of {unusable[0].scene}: {unusable[0].reason}"
        )
    if not episodes_out:  # every start was off our navigable map
        raise SceneError(
            f"none of the {len(starts or [])} episode starts on {len(paths)} scene(s) is on the navigable map "
            f"(e.g. {unnavigable[0].scene} at {unnavigable[0].position} in our mesh frame): check that "
            "the episode file is for these scenes, and the scenes' navigable area (eme-nav topdown SCENE)"
        )
    asked: dict = dict(seed=seed, episodes_per_scene=episodes, episode_steps=episode_steps, noisy_tv=noisy_tv)
    if starts is not None:
        asked.update(
            episodes_per_scene=None,
            episode_starts=len(starts),
            unnavigable_starts=unnavigable,
            scenes_without_episodes=without,
            starts_on_other_scenes=elsewhere,
            unusable_episodes=unusable if env_config.task.goal else None,
        )
    if env_config.task.goal:
        asked.update(task=env_config.task.name)
    result = EvalResult.of(episodes_out, **asked)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(result.to_json(), out / "eval.json")
    return result
