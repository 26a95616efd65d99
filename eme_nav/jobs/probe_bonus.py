"""What a bonus pays for each kind of move: a counterfactual probe from poses along random walks.

A bonus's payments during training mix what it would pay with how often each move happens: a random walk's
forward attempts are mostly partial or blocked (the agent is near a wall most of the time), and a blocked step
shows the same view twice. The probe takes that apart. Poses are sampled along random walks (uniform forward,
left and right) in each set of houses; from each pose the agent takes every action once (the pose restored in
between), and each bonus scores the resulting transition s -> s' as the first step of an episode (no history:
an episodic term pays its first-visit value). Transitions are grouped by what the move did, read from the
poses as training logs it (a turn; a forward attempt that moved the full step, part of it, or nothing), and by
where the pose was: in open space, or within ``near_wall`` metres of the edge of the navigable floor (where a
forward step can hit something).

A source is a trained run (its bonus, and its policy's action distribution where the bonus needs one: EME's ζ)
or a bonus at its initialisation (``init:NAME``, built as a run with that seed would build it, under a uniform
policy); each is probed at the turn angles asked for, at its own resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

from eme_nav.bonus.base import Bonus, LearnedBonus
from eme_nav.bonus.registry import make_bonus
from eme_nav.env.core import EnvConfig
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError
from eme_nav.rl.encoder import decode_observations, pack_observations
from eme_nav.rl.hardware import Hardware
from eme_nav.rl.policy import ActorCritic
from eme_nav.rl.storage import Transitions
from eme_nav.scene.navmap import NavMap
from eme_nav.sim.agent import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from eme_nav.training.config import BonusSettings, EnvSettings, RunSettings, TrainConfig
from eme_nav.training.evaluate import PolicyAgent
from eme_nav.training.run_folder import write_json_atomic
from eme_nav.training.train import MOVES, bonus_spec, encoder_config, move_kinds

PROBE_ACTIONS = (MOVE_FORWARD, TURN_LEFT, TURN_RIGHT)
PLACES = ("open", "near_wall", "all")


@dataclass(frozen=True)
class ProbeConfig:
    """Where and how much to probe.

    Attributes:
        scenes: the sets of houses (split names, folders or scenes), each probed on its own.
        poses: poses per set of houses, sampled along the random walks.
        walk_envs: random walkers per set of houses (each draws its own house at every episode).
        every: a pose is kept every ``every`` steps of a walk (consecutive poses are near copies).
        near_wall: metres from the edge of the navigable floor (the agent's centre) within which a pose is
            near a wall: a forward step of 0.25 m from there can be cut short.
        turn_angles: the turns (degrees) each source is probed with (the walks turn 10°).
        batch: poses probed together (``batch x 3`` agents in one ray cast per step).
        seed: seeds the walks.
    """

    scenes: tuple[str, ...] = ("train", "test")
    poses: int = 256
    walk_envs: int = 8
    every: int = 4
    near_wall: float = 0.25
    turn_angles: tuple[float, ...] = (10.0,)
    batch: int = 64
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.scenes:
            raise ConfigError("give at least one set of houses", "scenes")
        for name in ("poses", "walk_envs", "every", "batch"):
            if getattr(self, name) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)!r}", name.replace("_", "-"))
        if not self.near_wall > 0:
            raise ConfigError(f"must be > 0 metres, got {self.near_wall!r}", "near-wall")
        if not self.turn_angles or not all(0 < a < 360 for a in self.turn_angles):
            raise ConfigError(f"turns must lie in (0, 360) degrees, got {list(self.turn_angles)}", "turn-angles")


@dataclass(frozen=True)
class Source:
    """A bonus to probe: its label, the run's settings, the bonus's state (None: at initialisation) and the
    policy whose action distribution it may need (None: uniform)."""

    label: str
    config: TrainConfig
    num_actions: int
    state: dict | None
    policy: ActorCritic | None


def run_source(run: str | Path, hardware: Hardware = Hardware(device="cpu")) -> Source:
    """A trained run (its folder or checkpoint) as a source."""
    agent = PolicyAgent(run, hardware)
    if agent.config.bonus.name == "none":
        raise ConfigError(f"{agent.path} is plain PPO: it has no bonus to probe")
    label = f"{agent.config.bonus.name} @ {agent.steps:,} steps ({Path(run).name})"
    return Source(label, agent.config, agent.num_actions, agent.bonus_state, agent.policy)


def init_source(name: str, resolution: int = 64, seed: int = 0) -> Source:
    """Bonus ``name`` as a run with ``seed`` builds it before any update, at ``resolution`` pixels."""
    config = TrainConfig(
        env=EnvSettings(resolution=resolution), bonus=BonusSettings(name=name), run=RunSettings(seed=seed)
    )
    if name == "none":
        raise ConfigError("plain PPO (none) has no bonus to probe", "init")
    return Source(f"{name} at initialisation, {resolution} px", config, 3, None, None)


def walk_poses(envs: ExploreVectorEnv, count: int, every: int, seed: int) -> list[dict]:
    """``count`` poses (scene, position, yaw) every ``every`` steps along uniform random walks."""
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)
    poses: list[dict] = []
    step = 0
    while len(poses) < count:
        _, _, _, _, info = envs.step(rng.choice(PROBE_ACTIONS, size=envs.num_envs))
        step += 1
        if step % every == 0:
            poses += [
                {
                    "scene": str(info["scene"][i]),
                    "position": info["position"][i].copy(),
                    "yaw": float(info["heading"][i]),
                }
                for i in range(envs.num_envs)
            ]
    return poses[:count]


class Clearance:
    """Metres from a position's cell to the nearest cell off the navigable floor of its storey."""

    def __init__(self) -> None:
        self._maps: dict[tuple[int, int], np.ndarray] = {}

    def __call__(self, navmap: NavMap, position: np.ndarray) -> float:
        storey, rc = navmap.locate(position)
        key = (id(navmap), storey)
        if key not in self._maps:
            s = navmap.storeys[storey]
            self._maps[key] = ndimage.distance_transform_edt(s.navigable) * s.cell_size
        return float(self._maps[key][rc[0], rc[1]])


def _bonus(source: Source, num_envs: int) -> Bonus:
    """The source's bonus for ``num_envs`` fresh episodes: the run's learned state, the probe's own per-env
    episodic state (the run's is for its training envs)."""
    bonus = make_bonus(source.config.bonus.name, bonus_spec(source.config, source.num_actions, num_envs))
    if source.state is not None:
        fresh = bonus.episodic_state() if isinstance(bonus, LearnedBonus) else {}
        own = {k: v for k, v in bonus.state_dict().items() if k in bonus.episodic_buffers}
        bonus.load_state_dict({**source.state, **own})
        if isinstance(bonus, LearnedBonus):
            bonus.load_episodic_state(fresh)
    return bonus.eval()


def probe_transitions(source: Source, env: ExploreVectorEnv, poses: list[dict], batch: int) -> dict[str, np.ndarray]:
    """Every probe action from every pose: the bonus's terms, the move's kind and the action, flat."""
    enc = encoder_config(source.config)
    n = len(PROBE_ACTIONS)
    out: dict[str, list[np.ndarray]] = {}
    step = env.config.sim.actions.forward_step
    for k in range(0, len(poses), batch):
        chunk = poses[k : k + batch]
        starts = [{"scene": p["scene"], "position": p["position"], "yaw": p["yaw"]} for p in chunk for _ in range(n)]
        starts += [starts[-1]] * (env.num_envs - len(starts))  # a last, short batch: the spare agents idle
        obs, _ = env.reset(seed=k, options={"starts": starts})
        actions = np.tile(PROBE_ACTIONS, len(starts) // n + 1)[: env.num_envs]
        next_obs, *_ = env.step(actions)
        used = len(chunk) * n
        x = decode_observations(pack_observations(obs, enc), enc)[:used]
        nx = decode_observations(pack_observations(next_obs, enc), enc)[:used]
        a = torch.as_tensor(actions[:used])
        if source.policy is not None:
            with torch.no_grad():
                start = torch.ones(used, dtype=torch.bool)
                logits, _, _ = source.policy(x, source.policy.initial_hidden(used), start)
        else:
            logits = torch.zeros(used, source.num_actions)
        poses_t, next_t = torch.as_tensor(obs["pose"][:used]), torch.as_tensor(next_obs["pose"][:used])
        bonus = _bonus(source, used)
        transitions = Transitions(
            x=x[None], next_x=nx[None], actions=a[None], rewards=torch.zeros(1, used),
            dones=torch.zeros(1, used, dtype=torch.bool), episode_start=torch.ones(1, used, dtype=torch.bool),
            poses=poses_t[None], next_poses=next_t[None], logits=logits.float()[None],
            terminated=torch.zeros(1, used, dtype=torch.bool),
        )  # fmt: skip
        with torch.no_grad():
            terms = bonus.terms(transitions)
        kinds = move_kinds(a, poses_t, next_t, step)
        kind = np.select([kinds[m].numpy() for m in MOVES], list(MOVES), default="")
        for name, value in {**{t: v.reshape(-1).float().numpy() for t, v in terms.items()}, "kind": kind,
                            "pose": np.repeat(np.arange(k, k + len(chunk)), n)}.items():  # fmt: skip
            out.setdefault(name, []).append(value)
    return {name: np.concatenate(v) for name, v in out.items()}


def summarise(probe: dict[str, np.ndarray], near: np.ndarray) -> dict:
    """Per place (open / near a wall / all) and kind of move: the mean and median bonus, each term's mean, the
    count; and the ratio of a free forward step's mean bonus to a turn's (the table adds any forward attempt's, as
    the walk's mix of free, partial and blocked steps goes)."""
    place_of = near[probe["pose"]]
    terms = [t for t in probe if t not in ("kind", "pose")]
    out: dict = {}
    for place in PLACES:
        at = np.ones_like(place_of) if place == "all" else (place_of if place == "near_wall" else ~place_of)
        cells: dict = {}
        for kind in MOVES:
            m = at & (probe["kind"] == kind)
            cells[kind] = {"n": int(m.sum())}
            if m.any():
                cells[kind].update(median=float(np.median(probe["bonus"][m])),
                                   **{f"mean_{t}": float(probe[t][m].mean()) for t in terms})  # fmt: skip
        turn, free = cells["turn"].get("mean_bonus"), cells["forward_free"].get("mean_bonus")
        cells["free_vs_turn"] = free / turn if turn and free is not None and turn > 0 else math.nan
        forward = sum(cells[k]["n"] for k in MOVES[1:])
        cells["forward_free_share"] = cells["forward_free"]["n"] / forward if forward else math.nan
        out[place] = cells
    return out


def probe_bonus(sources: list[Source], config: ProbeConfig = ProbeConfig()) -> dict:
    """Each source's payments, per set of houses and turn angle (module docstring)."""
    walks: dict[str, tuple[list[dict], np.ndarray]] = {}
    clearance = Clearance()
    for scenes in config.scenes:
        walker = ExploreVectorEnv(config.walk_envs, scenes, EnvConfig())
        poses = walk_poses(walker, config.poses, config.every, config.seed)
        near = np.array(
            [clearance(walker.core.world(_scene_index(walker, p["scene"])).navmap, p["position"]) < config.near_wall
             for p in poses]
        )  # fmt: skip
        walks[scenes] = poses, near
    results = []
    for source in sources:
        base = source.config.env_config()
        for angle in config.turn_angles:
            env_config = replace(base, sim=replace(base.sim, actions=replace(base.sim.actions, turn_angle=angle)))
            for scenes, (poses, near) in walks.items():
                env = ExploreVectorEnv(min(config.batch, len(poses)) * len(PROBE_ACTIONS), scenes, env_config,
                                       autoreset=False)  # fmt: skip
                probe = probe_transitions(source, env, poses, config.batch)
                results.append({
                    "source": source.label, "bonus": source.config.bonus.name,
                    "resolution": source.config.env.resolution, "turn_angle": angle, "scenes": scenes,
                    "poses": len(poses), "near_wall_share": float(near.mean()), **summarise(probe, near),
                })  # fmt: skip
    return {
        "what": "mean bonus of each kind of move, every action taken from poses along random walks",
        "near_wall_m": config.near_wall,
        "poses_every": config.every,
        "seed": config.seed,
        "results": results,
    }


def forward_attempt_mean(cells: dict) -> float:
    """The mean bonus of a forward attempt as the walk's mix of free, partial and blocked steps goes."""
    kinds = [cells[k] for k in MOVES[1:] if "mean_bonus" in cells[k]]
    n = sum(c["n"] for c in kinds)
    return sum(c["n"] * c["mean_bonus"] for c in kinds) / n if n else math.nan


def _scene_index(envs: ExploreVectorEnv, scene: str) -> int:
    return [str(p) for p in envs.core.scene_paths].index(scene)


def table(result: dict) -> str:
    """The probe as a markdown table: one row per source, turn, houses and place."""
    head = ("| source | turn | houses | place | turn | forward free | forward partial | forward blocked | "
            "free / turn | any forward / turn | free share of forward |")  # fmt: skip
    rows = [head, "|" + "---|" * 11]
    for r in result["results"]:
        for place in PLACES:
            c = r[place]
            cells = [r["source"], f"{r['turn_angle']:g}°", r["scenes"], place.replace("_", " ")]
            turn = c["turn"].get("mean_bonus", math.nan)
            attempt = forward_attempt_mean(c) / turn if turn else math.nan
            cells += [_cell(c[k]) for k in MOVES] + [f"{c['free_vs_turn']:.2f}", f"{attempt:.2f}"]
            cells.append(f"{c['forward_free_share']:.0%}")
            rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows) + (
        f"\n(mean bonus [n]; near a wall: within {result['near_wall_m']} m of the edge of the navigable floor)"
    )


def write_probe(result: dict, out: Path) -> list[Path]:
    """``probe_bonus.json``, ``probe_bonus.md`` (the table) and ``probe_bonus.png`` (each source's mean bonus
    per kind of move, over all places) in ``out``."""
    from eme_nav.viz.plots import plot_grouped_bars

    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(result, out / "probe_bonus.json")
    text = out / "probe_bonus.md"
    tmp = text.with_name(text.name + ".tmp")
    tmp.write_text(table(result) + "\n")
    tmp.replace(text)
    panels: dict[str, dict[str, dict[str, float]]] = {}
    for r in result["results"]:
        turn = r["all"]["turn"].get("mean_bonus", math.nan)
        relative = {k.replace("forward_", "forward, ").replace("_", " "): r["all"][k].get("mean_bonus", math.nan) / turn
                    if turn else math.nan for k in MOVES[1:]}  # fmt: skip
        relative["forward, any attempt"] = forward_attempt_mean(r["all"]) / turn if turn else math.nan
        panel = panels.setdefault(f"{r['turn_angle']:g}° turns, {Path(r['scenes']).name} houses", {})
        panel[r["source"].split(" (")[0].replace(" steps", "").replace(" at initialisation", " init")] = relative
    figure = plot_grouped_bars(panels, out / "probe_bonus.png", "mean bonus of the move / a turn's",
                               "What a forward step pays against a turn, every action from the same poses",
                               line=1.0)  # fmt: skip
    return [out / "probe_bonus.json", text, figure]


def _cell(c: dict) -> str:
    return f"{c['mean_bonus']:.3g} [{c['n']}]" if "mean_bonus" in c else f"— [{c['n']}]"
