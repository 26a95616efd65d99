"""Habitat's scene datasets on small files written here in their layouts (no download)."""

from __future__ import annotations

import gzip
import io
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from meshes import room
from PIL import Image

from eme_nav.errors import SceneError
from eme_nav.scene.catalog import list_scenes
from eme_nav.scene.datasets import DATA_ENV, split_ids
from eme_nav.scene.hm3d import BASISU, join_glb, read_semantic_txt, split_glb
from eme_nav.scene.load import load_scene

SEMANTIC_TXT = 'HM3D Semantic Annotations\n1,FF0000,"floor",0\n2,00FF00,"wall, painted",0\n3,0000FF,"chair",1\n'
OBJECT_COLOURS = {1: (255, 0, 0), 2: (0, 255, 0), 3: (0, 0, 255)}


def _textured(mesh: trimesh.Trimesh, image: Image.Image) -> trimesh.Trimesh:
    uv = (mesh.vertices[:, :2] - mesh.vertices[:, :2].min(0)) / np.ptp(mesh.vertices[:, :2], 0).clip(1e-6)
    mesh = mesh.copy()
    mesh.visual = trimesh.visual.TextureVisuals(
        uv=uv, material=trimesh.visual.material.PBRMaterial(baseColorTexture=image)
    )
    return mesh


def _room_parts() -> list[trimesh.Trimesh]:
    return room(0, 0, 8, 6) + [
        trimesh.creation.box(extents=(0.5, 0.5, 0.8), transform=trimesh.transformations.translation_matrix((4, 3, 0.4)))
    ]


def _export(parts: list[trimesh.Trimesh]) -> bytes:
    scene = trimesh.Scene()
    for k, part in enumerate(parts):
        scene.add_geometry(part, node_name=f"part{k}", geom_name=f"part{k}")
    return scene.export(file_type="glb")


def to_basisu(glb: bytes) -> bytes:
    """The GLB with its PNG textures turned into KTX2 (ETC1S) under ``KHR_texture_basisu``, as HM3D ships."""
    import alktx2

    doc, binary = split_glb(glb, "test.glb")
    out = bytearray(binary)
    for texture in doc["textures"]:
        image = doc["images"][texture["source"]]
        view = doc["bufferViews"][image["bufferView"]]
        png = bytes(binary[view.get("byteOffset", 0) : view.get("byteOffset", 0) + view["byteLength"]])
        rgba = np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))
        ktx2 = alktx2.encode_raw_rgba_to_ktx2(rgba.tobytes(), rgba.shape[1], rgba.shape[0], codec="etc1s")
        out += b"\0" * (-len(out) % 4)
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(out), "byteLength": len(ktx2)})
        out += ktx2
        doc["images"].append({"bufferView": len(doc["bufferViews"]) - 1, "mimeType": "image/ktx2"})
        texture["extensions"] = {BASISU: {"source": len(doc["images"]) - 1}}
        del texture["source"]
    doc["buffers"][0]["byteLength"] = len(out)
    doc["extensionsUsed"] = doc.get("extensionsUsed", []) + [BASISU]
    doc["extensionsRequired"] = [BASISU]
    return join_glb(doc, bytes(out))


def _semantic_glb(painting: str) -> bytes:
    """The room painted one flat colour per object (floor slab 1, walls 2, chair 3): by vertex
    colour, by vertex colour on primitives that also have a material (as most exporters
    write them), or by texture (an RGBA atlas of the objects' colours, as HM3D ships)."""
    atlas = Image.fromarray(np.array([[[*OBJECT_COLOURS[o], 255] for o in (1, 2, 3)]], np.uint8)).resize(
        (48, 16), Image.NEAREST
    )
    painted = []
    for k, p in enumerate(_room_parts()):
        obj = 1 if k == 0 else 3 if k == 5 else 2
        p = p.copy()
        if painting == "texture":
            uv = np.tile([(obj - 0.5) / 3, 0.5], (len(p.vertices), 1))
            p.visual = trimesh.visual.TextureVisuals(
                uv=uv, material=trimesh.visual.material.PBRMaterial(baseColorTexture=atlas)
            )
        else:
            p.visual = trimesh.visual.ColorVisuals(
                p, vertex_colors=np.tile([*OBJECT_COLOURS[obj], 255], (len(p.vertices), 1))
            )
        painted.append(p)
    glb = _export(painted)
    if painting == "vertex+material":
        doc, binary = split_glb(glb, "semantic.glb")
        doc["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1]}}]
        for mesh in doc["meshes"]:
            for primitive in mesh["primitives"]:
                primitive["material"] = 0
        glb = join_glb(doc, binary)
    return glb


def write_hm3d_scene(folder, scene_id: str, basis: bool = True, semantics: bool = True, painting: str = "vertex"):
    """``{NNNNN-id}/{id}.basis.glb`` (KTX2 textures), ``{id}.semantic.glb`` (``painting``: see
    :func:`_semantic_glb`) and ``{id}.semantic.txt``."""
    folder.mkdir(parents=True)
    texture = Image.fromarray(
        np.repeat(np.array([[[200, 40, 40]], [[40, 40, 200]]], np.uint8), 16, axis=0).repeat(32, axis=1)
    )
    parts = [_textured(p, texture) for p in _room_parts()]
    glb = _export(parts)
    (folder / (f"{scene_id}.basis.glb" if basis else f"{scene_id}.glb")).write_bytes(to_basisu(glb) if basis else glb)
    if semantics:
        (folder / f"{scene_id}.semantic.glb").write_bytes(_semantic_glb(painting))
        (folder / f"{scene_id}.semantic.txt").write_text(SEMANTIC_TXT)
    (folder / f"{scene_id}.basis.navmesh").write_bytes(b"\0navmesh, not read")
    return folder


@pytest.fixture(scope="module")
def hm3d_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene_datasets") / "hm3d"
    write_hm3d_scene(root / "train" / "00000-aaaTrainOne", "aaaTrainOne", painting="texture")
    write_hm3d_scene(root / "train" / "00001-bbbTrainTwo", "bbbTrainTwo", basis=False)
    write_hm3d_scene(root / "val" / "00800-cccValOne", "cccValOne", painting="vertex+material")
    (root / "hm3d_annotated_basis.scene_dataset_config.json").write_text("{}")
    return root


def test_hm3d_splits_are_its_folders(hm3d_root, monkeypatch):
    assert [p.name for p in list_scenes("hm3d:train", hm3d_root)] == ["aaaTrainOne.basis.glb", "bbbTrainTwo.glb"]
    assert [p.name for p in list_scenes("hm3d:val", hm3d_root.parent)] == [
        "cccValOne.basis.glb"
    ]  # scene_datasets/ works too
    monkeypatch.setenv(DATA_ENV, str(hm3d_root))
    assert len(list_scenes("hm3d:val")) == 1
    import gymnasium as gym

    import eme_nav  # noqa: F401  registers the env

    env = gym.make("eme_nav/Explore-v0", scenes="hm3d:train", data_root=str(hm3d_root.parent))
    assert [p.name for p in env.unwrapped.core.scene_paths] == ["aaaTrainOne.basis.glb", "bbbTrainTwo.glb"]
    with pytest.raises(SceneError, match=r"no folder .*minival"):
        list_scenes("hm3d:minival")
    (hm3d_root / "minival" / "00802-onlyAnnotations").mkdir(parents=True)  # semantics downloaded, not the meshes
    (hm3d_root / "minival" / "00802-onlyAnnotations" / "onlyAnnotations.semantic.txt").write_text(SEMANTIC_TXT)
    with pytest.raises(
        SceneError, match=r"found 0 scenes in .*minival, and 1 scene folders without a mesh \(00802-onlyAnnotations"
    ):
        list_scenes("hm3d:minival")
    with pytest.raises(SceneError, match="has the splits train, val, minival"):
        list_scenes("hm3d:test")
    monkeypatch.delenv(DATA_ENV)
    with pytest.raises(SceneError, match="--data-root DIR"):
        list_scenes("hm3d:val")


def test_basisu_textures_are_decoded(hm3d_root):
    scene = load_scene(hm3d_root / "val" / "00800-cccValOne")
    assert scene.path.name == "cccValOne.basis.glb"
    assert scene.materials and scene.materials[0].texture is not None
    texture = scene.materials[0].texture.astype(int)
    assert (
        np.abs(texture[0] - [200, 40, 40]).max() < 20 and np.abs(texture[-1] - [40, 40, 200]).max() < 20
    )  # rows in order


def test_undecodable_textures_load_untextured_with_one_warning(hm3d_root, tmp_path):
    doc, binary = split_glb((hm3d_root / "val" / "00800-cccValOne" / "cccValOne.basis.glb").read_bytes(), "x")
    ktx2 = doc["images"][doc["textures"][0]["extensions"][BASISU]["source"]]
    view = doc["bufferViews"][ktx2["bufferView"]]
    broken = bytearray(binary)
    broken[view["byteOffset"] : view["byteOffset"] + view["byteLength"]] = b"\0" * view["byteLength"]
    path = tmp_path / "broken.basis.glb"
    path.write_bytes(join_glb(doc, bytes(broken)))
    with pytest.warns(UserWarning, match="cannot be read.*untextured") as caught:
        scene = load_scene(path)
    assert len([w for w in caught if "KTX2" in str(w.message)]) == 1
    assert not scene.materials and len(scene.faces) > 0


@pytest.mark.parametrize(
    "folder",
    ["train/00001-bbbTrainTwo", "train/00000-aaaTrainOne", "val/00800-cccValOne"],
    ids=["vertex colours", "texture", "vertex colours under a material"],
)
def test_hm3d_semantics_map_colours_to_objects(hm3d_root, folder):
    scene = load_scene(hm3d_root / folder)
    assert set(np.unique(scene.face_instance)) == {1, 2, 3}
    names = {scene.category_names[c] for c in scene.instance_category.values()}
    assert names == {"floor", "wall, painted", "chair"}
    top = scene.face_normals[:, 2] > 0.9
    z = scene.vertices[scene.faces][:, :, 2]
    chair_top = top & (z.min(1) > 0.7) & (z.max(1) < 1.0)
    assert (scene.face_instance[chair_top] == 3).all()
    assert scene.category_names[scene.instance_category[3]] == "chair"


def test_semantic_txt_quoted_commas_and_bad_rows(tmp_path):
    path = tmp_path / "x.semantic.txt"
    path.write_text(SEMANTIC_TXT)
    table = read_semantic_txt(path)
    assert table.category == {1: "floor", 2: "wall, painted", 3: "chair"}
    assert table.colour[2] == 0x00FF00 and table.region[3] == 1
    path.write_text("object_id,color\n1,FF0000,floor,0\n")
    with pytest.raises(SceneError, match="first line must be 'HM3D Semantic Annotations'"):
        read_semantic_txt(path)
    path.write_text('HM3D Semantic Annotations\n1,NOTHEX,"floor",0\n')
    with pytest.raises(SceneError, match="line 2"):
        read_semantic_txt(path)
    path.write_bytes(b"\xef\xbb\xbf" + SEMANTIC_TXT.encode())  # a BOM before the header is not part of it
    assert read_semantic_txt(path).category == table.category
    bad = {
        '1,FF0000,"a,0\n2,00FF00,"b",0': "line 2",  # an open quote does not swallow the next row
        "1,FFFFFFF,floor,0": "not 6 hex digits",
        '1,FF0000,"a",0\n1,00FF00,"b",0': "object 1 is listed twice",
        "1,FF0000,floor": "line 2",
        "": "lists no objects",
    }
    for rows, message in bad.items():
        path.write_text(f"HM3D Semantic Annotations\n{rows}\n")
        with pytest.raises(SceneError, match=message):
            read_semantic_txt(path)


def test_mp3d_splits_are_the_standard_lists(tmp_path):
    train, val, test = (split_ids("mp3d", s) for s in ("train", "val", "test"))
    assert (len(train), len(val), len(test)) == (61, 11, 18)
    assert not set(train) & set(val) and not set(train) & set(test) and not set(val) & set(test)
    root = tmp_path / "mp3d"
    for scene_id in val[:3]:
        (root / scene_id).mkdir(parents=True)
        (root / scene_id / f"{scene_id}.glb").write_bytes(_export(_room_parts()))
    with pytest.raises(SceneError, match=rf"found 3 of the split's 11 scenes in {root}"):
        list_scenes("mp3d:val", root)
    assert len(list_scenes("mp3d:all", root)) == 3


def test_gibson_flat_layout_and_its_lists(tmp_path, monkeypatch):
    train, val = split_ids("gibson", "train"), split_ids("gibson", "val")
    assert (len(train), len(val)) == (72, 14) and not set(train) & set(val)
    gibson = tmp_path / "gibson"
    gibson.mkdir()
    for name in val:
        (gibson / f"{name}.glb").write_bytes(_export(_room_parts()))
        (gibson / f"{name}.navmesh").write_bytes(b"\0")  # recomputed, never read
    assert [p.name for p in list_scenes("gibson:val", tmp_path)] == sorted(
        f"{n}.glb" for n in val
    )  # scene_datasets/ root
    assert len(list_scenes("gibson", gibson)) == len(list_scenes("gibson:all", gibson)) == 14
    with pytest.raises(SceneError, match=r"found 0 of the split's 72 scenes .*missing Adrian, Albertville"):
        list_scenes("gibson:train", gibson)
    scene = load_scene(gibson / "Cantwell.glb")
    assert (
        scene.up_axis == "z" and scene.unit_scale == 1.0
    )  # habitat's gravity along -Z: episode starts convert as they are
    with pytest.raises(SceneError, match="found 0 scenes"):
        list_scenes("replica", gibson)
    # run from scene_datasets/: a bare "gibson" with a data root is the dataset, not the folder of that name
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(DATA_ENV, raising=False)
    assert len(list_scenes("gibson", ".")) == 14
    with pytest.raises(SceneError, match="several meshes in folder gibson .*--scenes gibson --data-root gibson"):
        list_scenes("gibson")  # no root: the folder, which names the fix


_QUADS = np.array([[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]])  # outward


def _quad_box(lo, hi):
    corners = np.array(
        [[(hi if i & 1 else lo)[0], (hi if i & 2 else lo)[1], (hi if i & 4 else lo)[2]] for i in range(8)], float
    )
    return corners, _QUADS


def write_quad_ply(path, boxes, object_ids=None):
    """A binary PLY of quads (4-index faces) with vertex colours and, optionally, a per-face ``object_id``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    verts, quads, ids = [], [], []
    for k, (lo, hi) in enumerate(boxes):
        v, q = _quad_box(np.asarray(lo, float), np.asarray(hi, float))
        quads.append(q + 8 * k)
        verts.append(v)
        ids += [object_ids[k] if object_ids else 0] * 6
    verts, quads = np.concatenate(verts), np.concatenate(quads)
    header = [
        "ply",
        "format binary_little_endian 1.0",
        f"element vertex {len(verts)}",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        f"element face {len(quads)}",
        "property list uchar int vertex_indices",
    ]
    header += ["property int object_id"] if object_ids else []
    vertex = np.zeros(len(verts), [("p", "<f4", 3), ("c", "u1", 3)])
    vertex["p"], vertex["c"] = verts, (150, 120, 90)
    face = np.zeros(len(quads), [("n", "u1"), ("i", "<i4", 4)] + ([("o", "<i4")] if object_ids else []))
    face["n"], face["i"] = 4, quads
    if object_ids:
        face["o"] = ids
    path.write_bytes(("\n".join(header + ["end_header"]) + "\n").encode() + vertex.tobytes() + face.tobytes())
    return path


def test_replica_quad_mesh_and_semantics(tmp_path):
    boxes = [
        ((-0.1, -0.1, -0.2), (8.1, 6.1, 0.0)),
        ((-0.1, -0.1, 0.0), (0.0, 6.1, 2.5)),
        ((8.0, -0.1, 0.0), (8.1, 6.1, 2.5)),
        ((0.0, -0.1, 0.0), (8.0, 0.0, 2.5)),
        ((0.0, 6.0, 0.0), (8.0, 6.1, 2.5)),
        ((3.0, 2.0, 0.0), (4.0, 3.0, 0.7)),
    ]
    scene_dir = tmp_path / "replica" / "room_0"
    write_quad_ply(scene_dir / "mesh.ply", boxes)
    write_quad_ply(scene_dir / "habitat" / "mesh_semantic.ply", boxes, [1, 2, 2, 2, 2, 3])
    (scene_dir / "habitat" / "info_semantic.json").write_text(
        json.dumps(
            {
                "classes": [{"id": 40, "name": "floor"}, {"id": 93, "name": "wall"}, {"id": 80, "name": "table"}],
                "objects": [
                    {"id": 1, "class_id": 40, "class_name": "floor"},
                    {"id": 2, "class_id": 93, "class_name": "wall"},
                    {"id": 3, "class_id": 80, "class_name": "table"},
                ],
                "gravity_dir": [0, 0, -1],
            }
        )
    )
    (scene_dir / "textures").mkdir()  # the HDR ptex textures are not read
    [path] = list_scenes("replica", tmp_path / "replica")
    scene = load_scene(path)
    assert scene.num_triangles == 2 * 6 * len(boxes)
    assert set(np.unique(scene.face_instance)) == {1, 2, 3}
    table_top = (scene.face_normals[:, 2] > 0.9) & np.isclose(scene.vertices[scene.faces][:, :, 2].min(1), 0.7)
    assert table_top.sum() == 2 and (scene.face_instance[table_top] == 3).all()
    assert scene.category_names[scene.instance_category[3]] == "table"
    (scene_dir / "habitat" / "info_semantic.json").write_text('{"classes": []}')
    with pytest.raises(SceneError, match="not Replica's info_semantic.json"):
        load_scene(path)


# ----------------------------------------------------------------------------- habitat episode starts


def test_habitat_frame_both_ways():
    from eme_nav.scene.episodes import (
        habitat_rotation_to_yaw,
        habitat_to_mesh,
        mesh_to_habitat,
        yaw_to_habitat_rotation,
    )

    mesh = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 0.1]])
    assert np.allclose(mesh_to_habitat(mesh), [[1.0, 3.0, -2.0], [-4.0, 0.1, -0.5]])
    assert np.allclose(habitat_to_mesh(mesh_to_habitat(mesh)), mesh)
    assert habitat_rotation_to_yaw([0, 0, 0, 1]) == pytest.approx(90.0)  # habitat's -Z is the mesh's +Y
    s = np.sqrt(0.5)
    assert habitat_rotation_to_yaw([0, s, 0, s]) == pytest.approx(180.0)  # +90 deg about +Y: facing habitat -X
    for yaw in (0.0, 37.5, 90.0, 181.0, 359.0):
        assert habitat_rotation_to_yaw(yaw_to_habitat_rotation(yaw)) == pytest.approx(yaw % 360, abs=1e-9)
        # the heading's vector agrees with the position conversion
        forward_mesh = np.array([np.cos(np.radians(yaw)), np.sin(np.radians(yaw)), 0.0])
        x, y, z, w = yaw_to_habitat_rotation(yaw)
        theta = 2 * np.arctan2(y, w)
        assert np.allclose(mesh_to_habitat(forward_mesh), [-np.sin(theta), 0.0, -np.cos(theta)], atol=1e-9)


def _write_episodes(path, episodes, top_level=True):
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(path, "wt") as f:
        json.dump({"episodes": episodes if top_level else []}, f)
    if not top_level:
        (path.parent / "content").mkdir()
        with gzip.open(path.parent / "content" / "cccValOne.json.gz", "wt") as f:
            json.dump({"episodes": episodes}, f)
    return path


EPISODES = [
    {
        "episode_id": "0",
        "scene_id": "hm3d/val/00800-cccValOne/cccValOne.basis.glb",
        "start_position": [2.0, 0.0, -2.0],
        "start_rotation": [0.0, 0.0, 0.0, 1.0],
        "info": {"geodesic_distance": 3.0},
        "goals": [{"position": [5, 0, -4]}],
    },
    {
        "episode_id": "1",
        "scene_id": "hm3d/val/00800-cccValOne/cccValOne.basis.glb",
        "start_position": [6.0, 0.0, -4.5],
        "start_rotation": [0.0, 0.7071068, 0.0, 0.7071068],
    },
    {
        "episode_id": "2",
        "scene_id": "hm3d/val/00800-cccValOne/cccValOne.basis.glb",
        "start_position": [30.0, 0.0, -30.0],
        "start_rotation": [0.0, 0.0, 0.0, 1.0],
    },
]


def test_read_episodes_top_level_and_content(tmp_path):
    from eme_nav.scene.episodes import read_episodes

    for top in (True, False):
        starts = read_episodes(_write_episodes(tmp_path / str(top) / "val" / "val.json.gz", EPISODES, top))
        assert [s.episode_id for s in starts] == ["0", "1", "2"]
        assert (
            starts[0].scene == "cccValOne"
            and starts[0].position == (2.0, 2.0, 0.0)
            and starts[0].yaw_deg == pytest.approx(90)
        )
        assert starts[1].position == (6.0, 4.5, 0.0) and starts[1].yaw_deg == pytest.approx(180)


def test_pointnav_episodes_are_written_and_read_back_in_habitats_layout(tmp_path):
    from eme_nav.scene.episodes import NavEpisode, read_episodes, write_episodes

    episodes = [
        NavEpisode("0", "train_000", (1.0, 2.0, 0.0), 30.0, goal=(4.0, -1.5, 0.0), success_distance=0.2,
                   geodesic_distance=6.25, euclidean_distance=4.61),
        NavEpisode("1", "train_001", (0.5, 0.5, 3.2), 300.0, goal=(2.0, 0.5, 3.2), geodesic_distance=1.5),
    ]  # fmt: skip
    files = {"train_000": "train/train_000/train_000.glb", "train_001": "train/train_001/train_001.glb"}
    path = write_episodes(tmp_path / "val" / "val.json.gz", episodes, files)
    with gzip.open(path, "rt") as f:
        doc = json.load(f)
    first = doc["episodes"][0]
    assert first["scene_id"] == "train/train_000/train_000.glb" and first["goals"] == [
        {"position": [4.0, 0.0, 1.5], "radius": 0.2}
    ]  # habitat's frame: Y up
    assert first["info"] == {"geodesic_distance": 6.25, "euclidean_distance": 4.61} and "goals_by_category" not in doc
    back = read_episodes(path)
    assert [b.task for b in back] == ["pointgoal", "pointgoal"]
    for b, e in zip(back, episodes):
        assert (b.scene, b.position, b.goal, b.success_distance) == (e.scene, e.position, e.goal, e.success_distance)
        assert b.yaw_deg == pytest.approx(e.yaw_deg) and b.geodesic_distance == e.geodesic_distance
    assert np.isnan(back[1].euclidean_distance)
    with pytest.raises(SceneError, match="scene 'train_001' has no scene file"):
        write_episodes(tmp_path / "x.json.gz", episodes, {"train_000": "a.glb"})


def test_objectnav_episodes_share_their_goals_per_scene_and_category(tmp_path):
    from eme_nav.scene.episodes import GoalObject, NavEpisode, read_episodes, write_episodes

    chairs = (GoalObject("12", "chair", (3.0, 1.0, 0.5), ((2.5, 1.0, 0.0), (3.0, 0.2, 0.0))),
              GoalObject("15", "chair", (6.0, 2.0, 0.5), ((6.0, 1.2, 0.0),)))  # fmt: skip
    bed = (GoalObject("3", "bed", (1.0, 4.0, 0.3), ((1.0, 3.0, 0.0),)),)
    episodes = [NavEpisode("0", "x", (0.0, 0.0, 0.0), 0.0, object_category="chair", objects=chairs),
                NavEpisode("1", "x", (1.0, 0.0, 0.0), 90.0, object_category="chair", objects=chairs),
                NavEpisode("2", "x", (1.0, 1.0, 0.0), 180.0, object_category="bed", objects=bed)]  # fmt: skip
    path = write_episodes(tmp_path / "objectnav" / "val.json.gz", episodes, {"x": "scenes/x/x.glb"})
    with gzip.open(path, "rt") as f:
        doc = json.load(f)
    assert sorted(doc["goals_by_category"]) == ["x.glb_bed", "x.glb_chair"]  # habitat's goals_key
    assert all(e["goals"] == [] for e in doc["episodes"]) and doc["category_to_task_category_id"] == {
        "bed": 0, "chair": 1
    }  # fmt: skip
    back = read_episodes(path)
    assert [b.task for b in back] == ["objectgoal"] * 3
    assert back[0].objects == chairs and back[2].objects == bed and back[1].object_category == "chair"
    del doc["goals_by_category"]["x.glb_bed"]
    _write_doc(tmp_path / "broken" / "val.json.gz", doc)
    with pytest.raises(SceneError, match=r"episode 2 \('2'\).*goals_by_category\[x.glb_bed\]"):
        read_episodes(tmp_path / "broken" / "val.json.gz")


def _write_doc(path, doc):
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(path, "wt") as f:
        json.dump(doc, f)


def test_bad_episode_files(tmp_path):
    from eme_nav.scene.episodes import read_episodes

    (tmp_path / "plain.json.gz").write_text("not gzip")
    with pytest.raises(SceneError, match="not a gzipped JSON episode file"):
        read_episodes(tmp_path / "plain.json.gz")
    with pytest.raises(SceneError, match="episode file not found"):
        read_episodes(tmp_path / "missing.json.gz")
    bad = [{"episode_id": "7", "scene_id": "x.glb", "start_position": [1, 2], "start_rotation": [0, 0, 0, 1]}]
    with pytest.raises(SceneError, match="episode 0 .*start_position"):
        read_episodes(_write_episodes(tmp_path / "bad" / "val.json.gz", bad))
    with pytest.raises(SceneError, match="holds no episodes"):
        read_episodes(_write_episodes(tmp_path / "empty" / "val.json.gz", []))
    with pytest.raises(SceneError, match="is a folder: give the episode file inside it"):
        read_episodes(tmp_path / "empty")
    # a bad episode in a content/ file is named by that file and its own index
    split = tmp_path / "content_split" / "val"
    _write_episodes(split / "val.json.gz", EPISODES[:1], top_level=False)
    _write_episodes(split / "content" / "B.json.gz", bad)
    with pytest.raises(SceneError, match=r"content/B\.json\.gz: episode 0 \('7'\)"):
        read_episodes(split / "val.json.gz")


def test_replica_episode_scene_ids_name_the_scene_folder():
    from eme_nav.scene.datasets import scene_id

    assert scene_id(Path("replica/apartment_0/habitat/mesh_semantic.ply")) == "apartment_0"
    assert scene_id(Path("replica/apartment_0/mesh.ply")) == "apartment_0"
    assert scene_id(Path("mp3d/17DRP5sb8fy/17DRP5sb8fy.glb")) == "17DRP5sb8fy"


def test_a_tall_narrow_house_in_habitat_layout_loads_z_up(tmp_path):
    """Habitat's datasets are Z-up metres: a three-storey townhouse (15 x 5 m, 9 m tall), which
    the axis guess would read on its side, loads upright once its navmesh says it is habitat's."""
    parts = [p for k in range(3) for p in room(0, 0, 15, 5, z=3.0 * k, h=3.0)]
    glb = tmp_path / "gibson" / "Cantwell.glb"
    glb.parent.mkdir()
    glb.write_bytes(_export(parts))
    assert load_scene(glb).up_axis == "y"  # the guess, on a bare mesh
    (tmp_path / "gibson" / "Cantwell.navmesh").write_bytes(b"\0navmesh, not read")
    scene = load_scene(glb)
    assert scene.up_axis == "z" and scene.unit_scale == 1.0
    assert 9.0 <= np.ptp(scene.vertices, axis=0)[2] < 9.5 and np.ptp(scene.vertices, axis=0)[0] > 14.9  # upright
    assert any("habitat-sim dataset layout" in n for n in scene.notes)


def test_eval_from_habitat_starts(hm3d_root, tmp_path, capsys, monkeypatch):
    from eme_nav.cli import main
    from eme_nav.env import core

    loads = []
    load = core.World.load
    monkeypatch.setattr(core.World, "load", staticmethod(lambda *a, **k: loads.append(a[0]) or load(*a, **k)))
    path = _write_episodes(tmp_path / "val" / "val.json.gz", EPISODES)
    assert (
        main(
            [
                "eval",
                "--agent",
                "random",
                "--scenes",
                "hm3d:val",
                "--data-root",
                str(hm3d_root),
                "--episodes-file",
                str(path),
                "--steps",
                "3",
                "--quiet",
                "--out",
                str(tmp_path / "out"),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "2 episodes of 3 steps" in printed
    assert "not run: episode 2 of cccValOne starts off our navigable map" in printed
    result = json.loads((tmp_path / "out" / "eval.json").read_text())
    assert [e["episode_id"] for e in result["episodes"]] == ["0", "1"]
    assert result["unnavigable_starts"] == [{"episode_id": "2", "scene": "cccValOne", "position": [30.0, 30.0, 0.0]}]
    assert result["episode_starts"] == 3 and result["scenes_without_episodes"] == []
    assert result["starts_on_other_scenes"] == {}
    assert len(loads) == 1  # the env without the unnavigable start shares the world already loaded
    # starts on a scene outside the split are counted and said; starts all off the map are an error
    elsewhere = EPISODES[:1] + [{**EPISODES[0], "episode_id": "9", "scene_id": "hm3d/val/00900-XYZ/XYZ.basis.glb"}]
    path = _write_episodes(tmp_path / "other" / "val.json.gz", elsewhere)
    assert (
        main(
            [
                "eval",
                "--agent",
                "random",
                "--scenes",
                "hm3d:val",
                "--data-root",
                str(hm3d_root),
                "--episodes-file",
                str(path),
                "--steps",
                "2",
                "--quiet",
                "--out",
                str(tmp_path / "out2"),
            ]
        )
        == 0
    )
    assert "1 of the 2 episode starts are on scenes outside 'hm3d:val' (XYZ): not run" in capsys.readouterr().err
    assert json.loads((tmp_path / "out2" / "eval.json").read_text())["starts_on_other_scenes"] == {"XYZ": 1}
    path = _write_episodes(tmp_path / "off" / "val.json.gz", EPISODES[2:])
    assert (
        main(
            [
                "eval",
                "--agent",
                "random",
                "--scenes",
                "hm3d:val",
                "--data-root",
                str(hm3d_root),
                "--episodes-file",
                str(path),
                "--steps",
                "2",
                "--quiet",
            ]
        )
        != 0
    )
    assert "none of the 1 episode starts on 1 scene(s) is on the navigable map" in capsys.readouterr().err


def test_cli_refuses_a_missing_split_before_work(tmp_path, capsys):
    from eme_nav.cli import main

    assert main(["train", "--scenes", "mp3d:val", "--data-root", str(tmp_path), "--out", str(tmp_path / "run")]) != 0
    err = capsys.readouterr().err
    assert "found 0 of the split's 11 scenes" in err and not (tmp_path / "run").exists()


def test_vector_env_starts_each_env_where_told(hm3d_root):
    from eme_nav.env.vector import ExploreVectorEnv
    from eme_nav.errors import ConfigError

    env = ExploreVectorEnv(2, "hm3d:val", autoreset=False, data_root=str(hm3d_root))
    env.reset(
        seed=0,
        options={"starts": [{"position": (2.0, 2.0, 0.0), "yaw": 90.0}, {"position": (6.0, 4.5, 0.0), "yaw": 180.0}]},
    )
    states = [a.state for a in env.core.sim.agents]
    assert [tuple(np.round(s.position[:2], 3)) for s in states] == [(2.0, 2.0), (6.0, 4.5)]
    assert [s.yaw_deg for s in states] == [90.0, 180.0]
    with pytest.raises(ConfigError, match="starts has 1 entries for 2 envs"):
        env.reset(seed=0, options={"starts": [{"position": (2.0, 2.0, 0.0)}]})


def test_a_shipped_house_in_hm3d_layout_loads_with_the_same_objects(tmp_path):
    """`eme-nav scene to-hm3d`: KTX2 textures and a vertex-painted semantic GLB, read back as the original."""
    from pathlib import Path

    from eme_nav.cli import main

    source = Path(__file__).resolve().parents[1] / "scenes" / "test" / "test_000"
    assert main(["scene", "to-hm3d", str(source), str(tmp_path / "hm3d")]) == 0
    [path] = list_scenes("hm3d:val", tmp_path / "hm3d")
    original, copy = load_scene(source), load_scene(path)
    assert path.name == "test_000.basis.glb" and len(copy.materials) == len(original.materials) > 0
    assert np.array_equal(copy.faces, original.faces)
    labelled = original.face_instance > 0
    assert np.array_equal(copy.face_instance[labelled], original.face_instance[labelled])
    assert (copy.face_instance[~labelled] == 0).all()
    names = {copy.instance_names[i] for i in np.unique(copy.face_instance[labelled])}
    assert names == {original.instance_names[i] for i in np.unique(original.face_instance[labelled])}
    for a, b in zip(original.materials, copy.materials):  # ETC1S is lossy: close on average, not equal
        assert a.texture.shape == b.texture.shape and np.abs(a.texture.astype(int) - b.texture).mean() < 12


def test_a_semantic_mesh_without_colours_is_refused_with_the_likely_cause():
    from eme_nav.scene.hm3d import face_colours

    with pytest.raises(SceneError, match="neither a texture nor vertex colours.*pip install alktx2"):
        face_colours([trimesh.creation.box()], Path("x.semantic.glb"))
