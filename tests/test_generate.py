"""Procedural houses: determinism, MP3D file consistency, closed and connected geometry, shipped splits."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from eme_nav.errors import ConfigError
from eme_nav.scene.accel import RayCaster
from eme_nav.scene.generate import BENCHMARK_CONFIG, CATEGORIES, HouseConfig, _build, generate_house

SCENES = Path(__file__).resolve().parents[1] / "scenes"
SMALL = HouseConfig(min_rooms=3, max_rooms=4)


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, colours, faces, object_ids) of an MP3D-layout semantic PLY."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").split("\n")
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    assert header[3:10] == [
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        header[9],
    ]
    assert header[10:12] == ["property list uchar int vertex_indices", "property int object_id"]
    nv, nf = int(header[2].split()[-1]), int(header[9].split()[-1])
    v = np.frombuffer(data, np.dtype([("p", "<f4", 3), ("c", "u1", 3)]), nv, end)
    f = np.frombuffer(data, np.dtype([("n", "u1"), ("v", "<i4", 3), ("o", "<i4")]), nf, end + v.nbytes)
    assert end + v.nbytes + f.nbytes == len(data) and (f["n"] == 3).all()
    return v["p"], v["c"], f["v"], f["o"]


def read_house(path: Path) -> dict[str, list[list[str]]]:
    lines = path.read_text().splitlines()
    assert lines[0] == "ASCII 1.1"
    out: dict[str, list[list[str]]] = {}
    for line in lines[1:]:
        out.setdefault(line[0], []).append(line.split())
    return out


def files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def house(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate_house(5, tmp_path_factory.mktemp("a"), "h5", SMALL)


def test_same_seed_same_bytes_other_seed_other_house(house: Path, tmp_path: Path) -> None:
    again = generate_house(5, tmp_path / "again", "h5", SMALL)
    assert files(again) == files(house)
    other = generate_house(6, tmp_path / "other", "h5", SMALL)
    assert files(other)["h5.glb"] != files(house)["h5.glb"]


def test_glb_ply_house_agree(house: Path) -> None:
    scene = trimesh.load(house / "h5.glb", process=False)
    assert isinstance(scene, trimesh.Scene)
    textured = [g for g in scene.geometry.values() if getattr(g.visual.material, "baseColorTexture", None) is not None]
    assert textured and all(0 <= g.visual.uv.min() and g.visual.uv.max() <= 1 for g in textured)
    v, _, f, oid = read_ply(house / "h5_semantic.ply")
    assert sum(len(g.faces) for g in scene.geometry.values()) == len(f)
    parts = {}
    for name in scene.graph.nodes_geometry:
        object_id, category = name.rsplit("_", 1)[0].split("_", 1)
        parts.setdefault(int(object_id), set()).add(category)
    rec = read_house(house / "h5.house")
    categories = {int(c[1]): c[3] for c in rec["C"]}
    assert [c[3] for c in rec["C"]] == [name for name, _ in CATEGORIES]
    assert all(int(c[4]) == idx for c, (_, idx) in zip(rec["C"], CATEGORIES))
    objects = {int(o[1]): categories[int(o[3])] for o in rec["O"]}
    assert set(np.unique(oid)) == set(objects) == set(parts)
    assert all(parts[i] == {objects[i]} for i in objects)
    assert int(rec["H"][0][10]) == len(rec["R"]) and int(rec["H"][0][8]) == len(objects)
    regions = {int(r[1]) for r in rec["R"]}
    assert {int(o[2]) for o in rec["O"]} <= regions
    # same triangles in both files, in the same order
    order = sorted(scene.graph.nodes_geometry, key=lambda n: (int(n.split("_")[0]), int(n.rsplit("_", 1)[1])))
    glb_tris = np.concatenate(
        [
            trimesh.transform_points(scene.geometry[g].vertices, T)[scene.geometry[g].faces]
            for T, g in (scene.graph[n] for n in order)
        ]
    )
    np.testing.assert_allclose(glb_tris, v[f], atol=1e-5)


def _caster(folder: Path) -> tuple[RayCaster, dict[str, list[list[str]]]]:
    v, _, f, _ = read_ply(next(folder.glob("*_semantic.ply")))
    return RayCaster(v, f), read_house(next(folder.glob("*.house")))


def _closed_and_connected(folder: Path) -> None:
    caster, rec = _caster(folder)
    height = float(rec["R"][0][15])
    centres = np.array([[float(r[6]), float(r[7])] for r in rec["R"]])
    # closed: every horizontal ray from a room centre at 1.25 m stops within 15 m; floor and ceiling above and below
    ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    o = np.repeat(np.column_stack([centres, np.full(len(centres), 1.25)]), len(ang), axis=0)
    d = np.tile(np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)]), (len(centres), 1))
    assert (caster.distance(np.hstack([o, d]).astype(np.float32)) < 15).all()
    # 0.4 m off centre, beside the ceiling lamp
    up_down = np.hstack(
        [
            np.column_stack([centres + 0.4, np.full(len(centres), 1.25)]).repeat(2, axis=0),
            np.tile([[0, 0, -1], [0, 0, 1]], (len(centres), 1)),
        ]
    ).astype(np.float32)
    t = caster.distance(up_down).reshape(-1, 2)
    np.testing.assert_allclose(t[:, 0], 1.25, atol=1e-4)
    np.testing.assert_allclose(t[:, 1], height - 1.25, atol=1e-4)
    # connected: 5 cm cells with a 0.12 m clearance at 0.5 m and 1.2 m over a floor, flood-filled from room 0
    lo, hi = centres.min(axis=0) - 8, centres.max(axis=0) + 8
    xs, ys = np.arange(lo[0], hi[0], 0.05), np.arange(lo[1], hi[1], 0.05)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cells = np.column_stack([gx.ravel(), gy.ravel()])
    dirs = 0.12 * np.column_stack([np.cos(ang[::9]), np.sin(ang[::9]), np.zeros(8)])
    free = np.ones(len(cells), bool)
    for z in (0.5, 1.2):
        origin = np.column_stack([cells, np.full(len(cells), z)])
        rays = np.concatenate([np.repeat(origin, 8, axis=0), np.tile(dirs, (len(cells), 1))], axis=1)
        free &= ~caster.occluded(rays.astype(np.float32)).reshape(-1, 8).any(axis=1)
    down = np.column_stack([cells, np.full(len(cells), 0.5), np.zeros((len(cells), 2)), -np.ones(len(cells))])
    free &= np.abs(caster.distance(down.astype(np.float32)) - 0.5) < 1e-3
    labels, _ = ndimage.label(free.reshape(gx.shape))
    ids = labels[np.searchsorted(xs, centres[:, 0]), np.searchsorted(ys, centres[:, 1])]
    assert ids[0] > 0 and (ids == ids[0]).all(), f"rooms {np.flatnonzero(ids != ids[0])} unreachable from room 0"


def test_generated_house_is_closed_and_connected(house: Path) -> None:
    _closed_and_connected(house)


@pytest.mark.parametrize("house_id", ["train_000", "train_001", "val_000", "test_000", "test_007"])
def test_shipped_houses_closed_and_connected(house_id: str) -> None:
    _closed_and_connected(SCENES / house_id.split("_")[0] / house_id)


def test_shipped_manifest_matches_files() -> None:
    manifest = json.loads((SCENES / "manifest.json").read_text())
    counts = {s["name"]: s["count"] for s in manifest["splits"]}
    assert counts["train"] >= 16 and counts["val"] >= 4 and counts["test"] >= 8
    houses = manifest["houses"]
    for split in counts:
        mine = [h for h in houses if h["split"] == split]
        assert len(mine) == counts[split]
        others = [h for h in houses if h["split"] != split]
        assert not {h["seed"] for h in mine} & {h["seed"] for h in others}
        assert not {h["id"] for h in mine} & {h["id"] for h in others}
    for h in houses:
        total = 0
        for f in h["files"].values():
            data = (SCENES / f["path"]).read_bytes()
            assert hashlib.sha256(data).hexdigest() == f["sha256"], f["path"]
            total += len(data)
        assert total < 3_000_000
        assert h["triangles"] == len(read_ply(SCENES / h["files"]["semantic_ply"]["path"])[2])
    on_disk = {p.relative_to(SCENES).as_posix() for split in counts for p in SCENES.glob(f"{split}/*/*")}
    assert on_disk == {f["path"] for h in houses for f in h["files"].values()}


def _triangles(seed: int, config: HouseConfig) -> int:
    return sum(len(p[2]) for obj in _build(seed, config)[3] for p in obj.parts)


@pytest.mark.slow
def test_detail_scales_triangles_to_a_million() -> None:
    counts = {d: _triangles(0, HouseConfig(min_rooms=8, max_rooms=8, detail=d)) for d in (1, 2, 4, 8)}
    # tessellated faces give a quadratic in detail (partial tiles at room edges add the linear term)
    fit = np.polyfit([1, 2, 4], [counts[1], counts[2], counts[4]], 2)
    assert fit[0] > 0 and abs(np.polyval(fit, 8) - counts[8]) < 0.03 * counts[8]
    assert np.polyval(fit, BENCHMARK_CONFIG.detail) >= 1_000_000
    start = time.perf_counter()
    assert _triangles(0, BENCHMARK_CONFIG) >= 1_000_000
    assert time.perf_counter() - start < 15


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"detail": 0}, "detail=0"),
        ({"detail": 2.5}, "detail=2.5"),
        ({"min_rooms": 5, "max_rooms": 4}, "max_rooms=4"),
        ({"door_width": 0.3}, "door_width=0.3"),
        ({"texture_size": 100}, "texture_size=100"),
        ({"wall_height": (2.0, 2.5)}, "wall_height=(2.0, 2.5)"),
        ({"wall_thickness": 0.01}, "wall_thickness=0.01"),
        ({"furniture_density": -1.0}, "furniture_density=-1.0"),
        ({"room_side": (3.0, 2.0)}, "room_side=(3.0, 2.0)"),
        ({"extra_door_probability": 2.0}, "extra_door_probability=2.0"),
    ],
)
def test_bad_config_raises_config_error(kwargs: dict, named: str) -> None:
    with pytest.raises(ConfigError, match=named.replace("(", r"\(").replace(")", r"\)")):
        HouseConfig(**kwargs)


def test_bad_house_id_raises_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="house_id='a/b'"):
        generate_house(0, tmp_path, "a/b")
