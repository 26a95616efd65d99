"""Shared fixtures: the real shared scenes (skipped with a reason when absent) and small analytic meshes."""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

SHARED = Path(__file__).resolve().parents[2] / "shared"
SCENES = SHARED / "scenes"
AWS_DIR = SCENES / "aws_small_house"
AWS_GLB = AWS_DIR / "aws_small_house.glb"
AWS_COLLISION = AWS_DIR / "aws_small_house_collision.glb"
AWS_PLY = AWS_DIR / "aws_small_house_semantic.ply"
AWS_HOUSE = AWS_DIR / "aws_small_house.house"
WILLOW = SCENES / "willowgarage" / "willowgarage.glb"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared scene data not found at {path} (the shared/ folder beside the repo is absent)")
    return path


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return _need(SHARED)


@pytest.fixture(scope="session")
def aws_dir() -> Path:
    for p in (AWS_GLB, AWS_PLY, AWS_HOUSE):
        _need(p)
    return AWS_DIR


@pytest.fixture(scope="session")
def aws_collision() -> Path:
    return _need(AWS_COLLISION)


@pytest.fixture(scope="session")
def willow_glb() -> Path:
    return _need(WILLOW)


@pytest.fixture(scope="session")
def aws_scene(aws_dir):
    from eme_nav.scene.load import load_scene

    return load_scene(aws_dir)


# ----------------------------------------------------------------------------- analytic meshes


def quad(corners, flip: bool = False) -> trimesh.Trimesh:
    """Two triangles over four corners given counter-clockwise (seen from the front)."""
    v = np.asarray(corners, float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    if flip:
        f = f[:, ::-1]
    return trimesh.Trimesh(v, f, process=False)


def box_room_parts(size=(6.0, 4.0, 3.0)) -> dict[str, trimesh.Trimesh]:
    """An axis-aligned room [0,sx]x[0,sy]x[0,sz] as six inward-facing quads (12 triangles)."""
    sx, sy, sz = size
    return {
        "floor": quad([(0, 0, 0), (sx, 0, 0), (sx, sy, 0), (0, sy, 0)]),
        "ceiling": quad([(0, 0, sz), (0, sy, sz), (sx, sy, sz), (sx, 0, sz)]),
        "wall_xmin": quad([(0, 0, 0), (0, sy, 0), (0, sy, sz), (0, 0, sz)]),
        "wall_xmax": quad([(sx, 0, 0), (sx, 0, sz), (sx, sy, sz), (sx, sy, 0)]),
        "wall_ymin": quad([(0, 0, 0), (0, 0, sz), (sx, 0, sz), (sx, 0, 0)]),
        "wall_ymax": quad([(0, sy, 0), (sx, sy, 0), (sx, sy, sz), (0, sy, sz)]),
    }


def box_room(size=(6.0, 4.0, 3.0)) -> trimesh.Trimesh:
    return trimesh.util.concatenate(list(box_room_parts(size).values()))


# Z-up -> Y-up: (x, y, z) -> (x, z, -y); the loader's y->z rotation undoes it exactly.
Z_TO_Y = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)


def scene_from_parts(parts: dict[str, trimesh.Trimesh]) -> trimesh.Scene:
    s = trimesh.Scene()
    for name, m in parts.items():
        s.add_geometry(m, node_name=name, geom_name=name)
    return s


def write_glb(doc: dict, binary: bytes, path: Path) -> Path:
    """A minimal GLB container around a JSON document and one BIN chunk."""
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    data = struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(js), 0x4E4F534A) + js
    data += struct.pack("<II", len(binary), 0x004E4942) + binary
    path.write_bytes(data)
    return path


def png_bytes(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(image, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def caster_for(scene):
    from eme_nav.scene.accel import RayCaster

    return RayCaster(scene.vertices, scene.faces)


def _box(extents, centre, name):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    m.visual.face_colors = np.r_[np.random.default_rng(len(name)).integers(40, 255, 3), 255]
    return name, m


@pytest.fixture(scope="session")
def two_rooms(tmp_path_factory) -> Path:
    """8 x 4 m, 2.5 m high, closed; an inner wall at x = 0 with a 1 m doorway; a textured wall."""
    parts = [
        _box((8.4, 4.4, 0.1), (0, 0, -0.05), "1_floor"),
        _box((8.4, 4.4, 0.1), (0, 0, 2.55), "2_ceiling"),
        _box((8.4, 0.2, 2.5), (0, 2.1, 1.25), "3_wall"),
        _box((8.4, 0.2, 2.5), (0, -2.1, 1.25), "4_wall"),
        _box((0.2, 4.4, 2.5), (4.1, 0, 1.25), "5_wall"),
        _box((0.2, 4.4, 2.5), (-4.1, 0, 1.25), "6_wall"),
        _box((0.2, 1.5, 2.5), (0, 1.25, 1.25), "7_wall"),
        _box((0.2, 1.5, 2.5), (0, -1.25, 1.25), "8_wall"),
        _box((0.8, 0.8, 0.75), (2.5, 1.0, 0.375), "9_table"),
    ]
    scene = trimesh.Scene()
    for name, mesh in parts:
        scene.add_geometry(mesh, node_name=name, geom_name=name)
    path = tmp_path_factory.mktemp("scene") / "two_rooms.glb"
    scene.export(path)
    return path
