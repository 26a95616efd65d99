"""Habitat-lab episode files (PointNav / ObjectNav ``{split}.json.gz``) and habitat's frame.

Evaluating from the episode starts habitat-lab publishes makes coverage comparable with
habitat runs; with their goals, one episode set runs here and in habitat-lab. The layouts are
habitat-lab's ``PointNavDatasetV1`` (each episode's ``goals``: positions with a success radius)
and ``ObjectNavDatasetV1`` (each episode's ``object_category``, the goals shared per scene and
category in the file's ``goals_by_category``, keyed ``{scene file name}_{category}``, each goal
an object with the ``view_points`` from which an agent sees it), in
https://github.com/facebookresearch/habitat-lab (habitat/datasets/pointnav, object_nav).

Habitat's frame is the Z-up mesh frame turned so that +Y is up and -Z forward: a mesh point
``(x, y, z)`` is habitat's ``(x, z, -y)``. Headings here are eme-nav's yaw
(degrees, 0 = +X, counter-clockwise seen from above); habitat's rotations are quaternions
``[x, y, z, w]`` that turn the agent's forward axis, habitat's -Z.
"""

from __future__ import annotations

import gzip
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eme_nav.errors import SceneError
from eme_nav.scene.datasets import scene_id


def habitat_to_mesh(point) -> np.ndarray:
    """Habitat ``(x, y, z)`` (Y up) -> mesh ``(x, -z, y)`` (Z up)."""
    p = np.asarray(point, np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1)


def mesh_to_habitat(point) -> np.ndarray:
    """Mesh ``(x, y, z)`` (Z up) -> habitat ``(x, z, -y)`` (Y up)."""
    p = np.asarray(point, np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], -1)


def _rotate(q, v) -> np.ndarray:
    x, y, z, w = q
    u = np.array([x, y, z])
    return 2 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2 * w * np.cross(u, v)


def habitat_rotation_to_yaw(quaternion) -> float:
    """eme-nav's yaw of an agent with habitat rotation ``[x, y, z, w]``: where its forward
    axis (habitat -Z) points on the floor."""
    q = np.asarray(quaternion, np.float64)
    norm = np.linalg.norm(q)
    if q.shape != (4,) or not np.isfinite(q).all() or norm == 0:
        raise ValueError(f"a rotation must be a quaternion [x, y, z, w], got {np.asarray(quaternion).tolist()}")
    forward = habitat_to_mesh(_rotate(q / norm, np.array([0.0, 0.0, -1.0])))
    return math.degrees(math.atan2(forward[1], forward[0])) % 360.0


def yaw_to_habitat_rotation(yaw_deg: float) -> np.ndarray:
    """Habitat's ``[x, y, z, w]`` for eme-nav's yaw: a turn about habitat +Y; yaw 90 (facing
    mesh +Y, habitat -Z) is the identity."""
    half = math.radians(yaw_deg - 90.0) / 2
    return np.array([0.0, math.sin(half), 0.0, math.cos(half)])


@dataclass(frozen=True)
class EpisodeStart:
    """One habitat episode's start, converted: ``position`` on the floor in the mesh frame."""

    episode_id: str
    scene: str  # the scene id: the mesh's stem, e.g. TEEsavR23oF
    position: tuple[float, float, float]
    yaw_deg: float


Point = tuple[float, float, float]


@dataclass(frozen=True)
class GoalObject:
    """An ObjectNav goal: one instance of the episode's category, where it is and the navigable positions
    from which an agent sees it (``view_points``, mesh frame)."""

    object_id: str
    category: str
    position: Point
    view_points: tuple[Point, ...]


@dataclass(frozen=True)
class NavEpisode(EpisodeStart):
    """An episode with its goal: a PointNav episode's ``goal`` position, or an ObjectNav episode's
    ``object_category`` and its instances (``objects``); neither for an exploration episode. The
    distances are the file's (habitat's ``info``), NaN where it gives none."""

    goal: Point | None = None
    success_distance: float | None = None  # a PointNav goal's radius, where the file gives one
    object_category: str | None = None
    objects: tuple[GoalObject, ...] = ()
    geodesic_distance: float = math.nan
    euclidean_distance: float = math.nan

    @property
    def task(self) -> str:
        return "objectgoal" if self.object_category is not None else "pointgoal" if self.goal is not None else "explore"


#: The episode sets shipped with the houses: ``{set}:{split}`` names ``episodes/{set}/{split}.json.gz`` there.
SHIPPED_SETS = ("pointnav", "objectnav")


def episodes_path(spec: str | Path) -> Path:
    """An episode file's path: a file, or a shipped set named ``pointnav:test``, ``objectnav:val``..."""
    from eme_nav.scene.catalog import shipped_scenes_dir

    name, _, split = str(spec).partition(":")
    if name in SHIPPED_SETS and split and not Path(spec).exists():
        return shipped_scenes_dir() / "episodes" / name / f"{split}.json.gz"
    return Path(spec).expanduser()


def read_episodes(path: str | Path) -> list[NavEpisode]:
    """Every episode of a habitat-lab episode file (or a shipped set, :func:`episodes_path`). As
    habitat-lab's ``PointNavDatasetV1`` does, a ``content/`` folder beside the file (HM3D's and Gibson's v1
    splits) adds the episodes of each scene, ``content/{scene}.json.gz``, to the file's own list (empty in
    those splits)."""
    path = episodes_path(path)
    doc = _read_json_gz(path)
    if not isinstance(doc.get("episodes"), list):
        raise SceneError(
            f"{path} has no 'episodes' list: give a habitat-lab PointNav/ObjectNav episode file ({{split}}.json.gz)"
        )
    content = path.parent / "content"
    files = [(path, doc)]
    if content.is_dir():
        files += [(f, _read_json_gz(f)) for f in sorted(content.glob("*.json.gz"))]
    out = [
        _episode(e, k, f, d.get("goals_by_category") or {})
        for f, d in files
        for k, e in enumerate(d.get("episodes", []))
    ]
    if not out:
        raise SceneError(
            f"{path} holds no episodes{' (nor does ' + str(content) + ')' if content.is_dir() else ''}: "
            "give the split's episode file"
        )
    return out


def _point(p) -> Point:
    x, y, z = (round(float(c), 6) for c in habitat_to_mesh(np.asarray(p, np.float64).reshape(3)))
    return (x, y, z)


def _episode(e, k: int, path: Path, goals_by_category: dict) -> NavEpisode:
    """Episode ``k`` of the file ``path`` (the file and index an error names)."""
    what = "scene_id, start_position [x, y, z], start_rotation [x, y, z, w]"
    try:
        info = e.get("info") or {}
        category = e.get("object_category")
        goals = e.get("goals") or []
        goal = None
        objects: tuple[GoalObject, ...] = ()
        if category is not None:
            what += f" and object_category's goals (goals_by_category[{Path(e['scene_id']).name}_{category}])"
            goals = goals or goals_by_category[f"{Path(e['scene_id']).name}_{category}"]
            objects = tuple(_object(g, category) for g in goals)
        elif goals:
            what += " and goals [{position: [x, y, z]}]"
            goal = _point(goals[0]["position"])
        return NavEpisode(
            str(e.get("episode_id", k)),
            scene_id(Path(e["scene_id"])),
            _point(e["start_position"]),
            round(habitat_rotation_to_yaw(e["start_rotation"]), 6),
            goal=goal,
            success_distance=float(goals[0]["radius"]) if goal is not None and goals[0].get("radius") else None,
            object_category=category,
            objects=objects,
            geodesic_distance=float(info.get("geodesic_distance", math.nan)),
            euclidean_distance=float(info.get("euclidean_distance", math.nan)),
        )
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        raise SceneError(
            f"{path}: episode {k} ({e.get('episode_id', '?') if isinstance(e, dict) else e!r}) is not a "
            f"habitat episode with {what} ({type(exc).__name__}: {exc})"
        ) from exc


def _object(g: dict, category: str) -> GoalObject:
    views = tuple(_point(v["agent_state"]["position"]) for v in g.get("view_points") or [])
    return GoalObject(str(g.get("object_id", "")), category, _point(g["position"]), views)


def write_episodes(path: str | Path, episodes: list[NavEpisode], scene_files: dict[str, str]) -> Path:
    """``episodes`` as a habitat-lab episode file at ``path`` (``.json.gz``), PointNav's layout or, for
    ObjectNav episodes, ObjectNav's (goals once per scene and category, with the category table);
    ``scene_files`` maps each scene id to the ``scene_id`` path the file gives (relative to the
    dataset's scene folder, as habitat's files do). Written atomically."""
    path = Path(path)
    doc: dict[str, Any] = {"episodes": []}
    goals_by_category: dict[str, list] = {}
    for e in episodes:
        if e.scene not in scene_files:
            raise SceneError(f"episode {e.episode_id}: scene {e.scene!r} has no scene file to name in {path}")
        record: dict[str, Any] = {
            "episode_id": e.episode_id,
            "scene_id": scene_files[e.scene],
            "start_position": _habitat(e.position),
            "start_rotation": [round(float(c), 6) for c in yaw_to_habitat_rotation(e.yaw_deg)],
            "info": {k: round(v, 4) for k, v in (("geodesic_distance", e.geodesic_distance),
                                                  ("euclidean_distance", e.euclidean_distance)) if math.isfinite(v)},
            "goals": [],
            "shortest_paths": None,
            "start_room": None,
        }  # fmt: skip
        if e.object_category is not None:
            record["object_category"] = e.object_category
            key = f"{Path(scene_files[e.scene]).name}_{e.object_category}"
            goals_by_category.setdefault(key, [_object_record(o) for o in e.objects])
        elif e.goal is not None:
            record["goals"] = [{"position": _habitat(e.goal), "radius": e.success_distance}]
        doc["episodes"].append(record)
    if goals_by_category:
        categories = sorted({e.object_category for e in episodes if e.object_category is not None})
        doc["goals_by_category"] = goals_by_category
        doc["category_to_task_category_id"] = {c: i for i, c in enumerate(categories)}
        doc["category_to_mp3d_category_id"] = {c: i for i, c in enumerate(categories)}
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as raw, gzip.GzipFile("", "wb", fileobj=raw, mtime=0) as f:  # the same bytes each time
        f.write(json.dumps(doc).encode())
    partial.replace(path)
    return path


def _habitat(p) -> list[float]:
    return [round(float(c), 6) for c in mesh_to_habitat(np.asarray(p, np.float64))]


def _object_record(o: GoalObject) -> dict:
    views = [{"agent_state": {"position": _habitat(v), "rotation": [0.0, 0.0, 0.0, 1.0]}, "iou": None}
             for v in o.view_points]  # fmt: skip
    return {"object_id": o.object_id, "object_name": f"{o.category}_{o.object_id}", "object_category": o.category,
            "position": _habitat(o.position), "room_id": None, "room_name": None, "view_points": views}  # fmt: skip


def _read_json_gz(path: Path) -> dict:
    if path.is_dir():
        raise SceneError(f"{path} is a folder: give the episode file inside it ({{split}}.json.gz)")
    if not path.is_file():
        raise SceneError(f"episode file not found: {path}")
    try:
        with gzip.open(path, "rt", encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SceneError(
            f"{path} is not a gzipped JSON episode file ({type(exc).__name__}: {exc}): download it again"
        ) from exc
    if not isinstance(doc, dict):
        raise SceneError(f"{path} is not a habitat episode file (its JSON is not an object with 'episodes')")
    return doc
