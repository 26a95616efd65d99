"""Turn what a user names — a scene, a folder of scenes, a split — into a list of scene paths."""

from __future__ import annotations

from pathlib import Path

from eme_nav.errors import SceneError
from eme_nav.scene.load import MESH_SUFFIXES, resolve_mesh_path

SPLITS = ("train", "val", "test")


def shipped_scenes_dir() -> Path:
    """The repository's ``scenes/`` folder (generated houses in train/val/test splits)."""
    return Path(__file__).resolve().parents[2] / "scenes"


def list_scenes(spec: str | Path | list | tuple) -> list[Path]:
    """Scene mesh paths for ``spec``: a mesh file, a scene folder, a folder of scene folders
    (a split such as ``scenes/train``; a bare ``train``/``val``/``test`` names the shipped
    split), or a list of any of these. Sorted, so order is stable."""
    if isinstance(spec, (list, tuple)):
        out = [p for item in spec for p in list_scenes(item)]
        if not out:
            raise SceneError("the scene list is empty: give at least one scene or split folder")
        return out
    p = Path(spec)
    if not p.exists() and str(spec) in SPLITS:
        p = shipped_scenes_dir() / str(spec)
    if not p.exists():
        raise SceneError(f"scene or split not found: {p} (give a mesh file, a scene folder or a split folder such as scenes/train)")
    if p.is_file():
        return [resolve_mesh_path(p)]
    if any(f.suffix.lower() in MESH_SUFFIXES for f in p.iterdir() if f.is_file()):
        return [resolve_mesh_path(p)]
    scenes = sorted(resolve_mesh_path(d) for d in p.iterdir() if d.is_dir() and _has_mesh(d))
    if not scenes:
        raise SceneError(f"no scenes in {p}: expected a mesh file or sub-folders that each hold one")
    return scenes


def _has_mesh(folder: Path) -> bool:
    return any(f.suffix.lower() in MESH_SUFFIXES for f in folder.iterdir() if f.is_file())
