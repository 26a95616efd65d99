"""Renderer against analytic answers: z-depth in a box room, per-face ids, texel colours."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from conftest import box_room, box_room_parts, caster_for, quad, scene_from_parts
from PIL import Image

from eme_nav.render.camera import CameraConfig
from eme_nav.render.renderer import Renderer
from eme_nav.scene.load import LoadConfig, load_scene

ROOM = (6.0, 4.0, 3.0)


@pytest.fixture(scope="module")
def room_scene(tmp_path_factory):
    path = tmp_path_factory.mktemp("room") / "room.ply"
    box_room(ROOM).export(path)
    return load_scene(path, LoadConfig(up_axis="z"))


def analytic_depth(camera: CameraConfig, position, yaw_deg: float, planes) -> np.ndarray:
    """Per-pixel z-depth to the nearest of axis-aligned ``planes`` [(axis, value)], from first principles."""
    f = camera.width / (2 * math.tan(math.radians(camera.hfov) / 2))
    u = (np.arange(camera.width) + 0.5 - camera.width / 2) / f
    v = (np.arange(camera.height) + 0.5 - camera.height / 2) / f
    uu, vv = np.meshgrid(u, v)
    yaw = math.radians(yaw_deg)
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    d = forward + uu[..., None] * right + vv[..., None] * down  # unit forward component: t is z-depth
    o = np.asarray(position, float) + [0, 0, camera.sensor_height]
    best = np.full(uu.shape, np.inf)
    for axis, value in planes:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (value - o[axis]) / d[..., axis]
        best = np.where((t > 0) & (t < best), t, best)
    return best


ROOM_PLANES = [(0, 0.0), (0, ROOM[0]), (1, 0.0), (1, ROOM[1]), (2, 0.0), (2, ROOM[2])]


@pytest.mark.parametrize("size", [(32, 24), (64, 64)])
@pytest.mark.parametrize("yaw", [0.0, 30.0, 90.0, 137.5, 200.0, -45.0])
def test_depth_matches_planes(room_scene, size, yaw):
    camera = CameraConfig(width=size[0], height=size[1], hfov=90.0, max_depth=100.0)
    renderer = Renderer(room_scene, caster_for(room_scene), camera)
    pos = (2.3, 1.4, 0.0)
    views = renderer.render(np.array([pos]), np.array([yaw]))
    assert views.depth.shape == (1, size[1], size[0]) and views.depth.dtype == np.float32
    expected = analytic_depth(camera, pos, yaw, ROOM_PLANES)
    np.testing.assert_allclose(views.depth[0], expected, atol=1e-3, rtol=0)


@pytest.mark.parametrize("hfov", [60.0, 110.0])
def test_depth_other_fov_and_height(room_scene, hfov):
    camera = CameraConfig(width=40, height=30, hfov=hfov, sensor_height=0.8, max_depth=100.0)
    renderer = Renderer(room_scene, caster_for(room_scene), camera)
    pos = (4.1, 2.9, 0.3)
    views = renderer.render(np.array([pos]), np.array([250.0]))
    np.testing.assert_allclose(views.depth[0], analytic_depth(camera, pos, 250.0, ROOM_PLANES), atol=1e-3, rtol=0)


def test_depth_clipped_to_max_depth_and_zero_on_miss(tmp_path):
    # a long open corridor floor with a far wall 15 m away; nothing above 3 m and nothing behind the camera
    floor = quad([(-1, -8, 0), (15, -8, 0), (15, 8, 0), (-1, 8, 0)])
    far = quad([(15, -8, 0), (15, 8, 0), (15, 8, 3), (15, -8, 3)])
    path = tmp_path / "corridor.ply"
    trimesh.util.concatenate([floor, far]).export(path)
    scene = load_scene(path, LoadConfig(up_axis="z", unit_scale=1.0))
    camera = CameraConfig(width=32, height=32, max_depth=10.0)
    views = Renderer(scene, caster_for(scene), camera).render(np.zeros((1, 3)), np.zeros(1))
    depth = views.depth[0]
    f = camera.focal
    uu, vv = np.meshgrid((np.arange(32) + 0.5 - 16) / f, (np.arange(32) + 0.5 - 16) / f)
    d = np.stack([np.ones_like(uu), -uu, -vv], -1)  # yaw 0: forward +x, right -y, down -z
    o = np.array([0.0, 0.0, 1.25])
    expected = np.full(uu.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = -o[2] / d[..., 2]
    p = o + t_floor[..., None] * d
    ok = (t_floor > 0) & (p[..., 0] >= -1) & (p[..., 0] <= 15) & (np.abs(p[..., 1]) <= 8)
    expected = np.where(ok, t_floor, expected)
    t_wall = 15.0 / d[..., 0]
    p = o + t_wall[..., None] * d
    ok = (np.abs(p[..., 1]) <= 8) & (p[..., 2] >= 0) & (p[..., 2] <= 3) & (t_wall < expected)
    expected = np.where(ok, t_wall, expected)
    margin = 0.05  # stay clear of the edges of the two quads
    sky = ~np.isfinite(expected)
    p_far = o + 15.0 * d
    edge = (np.abs(np.abs(p_far[..., 1]) - 8) < 15 * margin) | (np.abs(p_far[..., 2] - 3) < 15 * margin)
    assert sky.sum() > 100
    assert (depth[sky & ~edge] == 0).all()
    assert (views.instance[0][sky & ~edge] == -1).all() and (views.category[0][sky & ~edge] == -1).all()
    assert (views.rgb[0][sky & ~edge] == 0).all()
    near = np.isfinite(expected) & (expected < 10.0 - 1e-2) & ~edge
    far_px = np.isfinite(expected) & (expected > 10.0 + 1e-2) & ~edge
    assert far_px.sum() > 10 and near.sum() > 10
    np.testing.assert_allclose(depth[near], expected[near], atol=1e-3)
    assert (depth[far_px] == np.float32(10.0)).all()
    assert depth.max() <= 10.0


@pytest.fixture(scope="module")
def labelled_room(tmp_path_factory):
    parts = box_room_parts(ROOM)
    names = {
        "floor": "1_floor_0",
        "ceiling": "2_ceiling_0",
        "wall_xmin": "3_door_0",
        "wall_xmax": "4_window_0",
        "wall_ymin": "5_picture_0",
        "wall_ymax": "6_shelf_0",
    }
    path = tmp_path_factory.mktemp("labelled") / "labelled.glb"
    scene_from_parts({names[k]: v for k, v in parts.items()}).export(path)
    return load_scene(path, LoadConfig(up_axis="z"))


def test_semantic_ids_equal_hit_face_ids(labelled_room):
    scene = labelled_room
    assert len(set(scene.category_names.values())) == 6
    caster = caster_for(scene)
    camera = CameraConfig(width=48, height=36)
    renderer = Renderer(scene, caster, camera)
    pos = np.array([[1.5, 1.0, 0.0], [4.5, 3.0, 0.0], [3.0, 2.0, 0.4]])
    yaws = np.array([30.0, 200.0, 95.0])
    views = renderer.render(pos, yaws)
    hits = caster.cast(renderer.rays(pos, yaws).reshape(-1, 6))
    face = hits.face.reshape(views.instance.shape)
    assert (face >= 0).all()
    np.testing.assert_array_equal(views.instance, scene.face_instance[face])
    np.testing.assert_array_equal(views.category, scene.face_category[face])
    # several objects in view, and the name matches geometry: straight ahead at yaw 0 from the centre is the x-max wall
    assert len(np.unique(views.instance)) >= 4
    centre = renderer.render(np.array([[3.0, 2.0, 0.0]]), np.array([0.0]))
    name = scene.instance_names[int(centre.instance[0, 18, 24])]
    assert "window" in name
    left = renderer.render(np.array([[3.0, 2.0, 0.0]]), np.array([90.0]))
    assert "shelf" in scene.instance_names[int(left.instance[0, 18, 24])]
    # the floor is below the horizon, the ceiling above
    assert "floor" in scene.instance_names[int(centre.instance[0, -1, 24])]
    assert "ceiling" in scene.instance_names[int(centre.instance[0, 0, 24])]


GRID = np.array(
    [
        [[(37 * (4 * r + c) + 11) % 256, (91 * (4 * r + c) + 50) % 256, (23 * r + 61 * c + 7) % 256] for c in range(4)]
        for r in range(4)
    ],
    np.uint8,
)


@pytest.fixture(scope="module")
def texture_wall(tmp_path_factory):
    """A 4 x 4 m wall at x = 2 facing the origin, centred at the camera height, with a 4x4 texel grid."""
    z0, z1 = 1.25 - 2.0, 1.25 + 2.0
    wall = quad([(2, 2, z0), (2, -2, z0), (2, -2, z1), (2, 2, z1)])  # u grows along -y (image right), v along +z
    material = trimesh.visual.material.PBRMaterial(
        baseColorTexture=Image.fromarray(GRID), baseColorFactor=[255, 255, 255, 255]
    )
    wall.visual = trimesh.visual.TextureVisuals(uv=np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float), material=material)
    path = tmp_path_factory.mktemp("tex") / "wall.glb"
    wall.export(path)
    return load_scene(path, LoadConfig(up_axis="z", unit_scale=1.0))


def test_rgb_equals_texel_colours(texture_wall):
    scene = texture_wall
    assert len(scene.materials) == 1
    camera = CameraConfig(width=16, height=16, hfov=90.0)
    views = Renderer(scene, caster_for(scene), camera).render(np.zeros((1, 3)), np.zeros(1))
    # at 2 m the 90° view spans exactly the 4 m wall: 4 pixels per texel, texture upright
    expected = np.repeat(np.repeat(GRID, 4, axis=0), 4, axis=1)
    np.testing.assert_array_equal(views.rgb[0], expected)
    np.testing.assert_allclose(views.depth[0], 2.0, atol=1e-4)


@pytest.mark.parametrize("yaw,size", [(20.0, (37, 29)), (-25.0, (50, 40))])
def test_rgb_texels_analytic_uv(texture_wall, yaw, size):
    scene = texture_wall
    camera = CameraConfig(width=size[0], height=size[1], hfov=70.0)
    pos = np.array([[-0.3, 0.2, 0.1]])
    views = Renderer(scene, caster_for(scene), camera).render(pos, np.array([yaw]))
    f = camera.focal
    uu, vv = np.meshgrid((np.arange(size[0]) + 0.5 - size[0] / 2) / f, (np.arange(size[1]) + 0.5 - size[1] / 2) / f)
    y = math.radians(yaw)
    d = np.stack([math.cos(y) + uu * math.sin(y), math.sin(y) - uu * math.cos(y), -vv], -1)
    o = pos[0] + [0, 0, 1.25]
    t = (2.0 - o[0]) / d[..., 0]
    hit = o + t[..., None] * d
    u = (2.0 - hit[..., 1]) / 4.0
    v = (hit[..., 2] - (1.25 - 2.0)) / 4.0
    on = (u > 0) & (u < 1) & (v > 0) & (v < 1) & (t > 0)
    col, row = u * 4, (1 - v) * 4
    inner = on & (np.abs(col - np.round(col)) > 0.02) & (np.abs(row - np.round(row)) > 0.02)
    assert inner.sum() > 0.4 * inner.size
    expected = GRID[np.clip(row.astype(int), 0, 3), np.clip(col.astype(int), 0, 3)]
    np.testing.assert_array_equal(views.rgb[0][inner], expected[inner])
    off = (t <= 0) | (u < -0.02) | (u > 1.02) | (v < -0.02) | (v > 1.02)
    assert off.any()
    assert (views.rgb[0][off] == 0).all() and (views.depth[0][off] == 0).all()


def test_vertex_colour_interpolated(tmp_path):
    wall = quad([(2, 2, -1), (2, -2, -1), (2, -2, 3), (2, 2, 3)])
    colours = np.array([[200, 0, 0, 255], [0, 200, 0, 255], [0, 0, 200, 255], [100, 100, 100, 255]], np.uint8)
    mesh = trimesh.Trimesh(wall.vertices, wall.faces, vertex_colors=colours, process=False)
    mesh.export(tmp_path / "vc.ply")
    scene = load_scene(tmp_path / "vc.ply", LoadConfig(up_axis="z", unit_scale=1.0))
    caster = caster_for(scene)
    renderer = Renderer(scene, caster, CameraConfig(width=20, height=20))
    views = renderer.render(np.zeros((1, 3)), np.zeros(1))
    hits = caster.cast(renderer.rays(np.zeros((1, 3)), np.zeros(1)).reshape(-1, 6))
    b1, b2 = hits.uv[:, 0].astype(float), hits.uv[:, 1].astype(float)
    corner = scene.corner_color[hits.face].astype(float)
    expected = (1 - b1 - b2)[:, None] * corner[:, 0] + b1[:, None] * corner[:, 1] + b2[:, None] * corner[:, 2]
    hit = hits.face >= 0
    got = views.rgb.reshape(-1, 3)[hit].astype(float)
    assert np.abs(got - expected[hit]).max() <= 1.0
    assert len(np.unique(views.rgb.reshape(-1, 3), axis=0)) > 20


def test_batched_equals_single(labelled_room):
    scene = labelled_room
    renderer = Renderer(scene, caster_for(scene), CameraConfig(width=24, height=20))
    rng = np.random.default_rng(0)
    pos = np.column_stack([rng.uniform(0.5, 5.5, 5), rng.uniform(0.5, 3.5, 5), np.zeros(5)])
    yaws = rng.uniform(-180, 360, 5)
    batch = renderer.render(pos, yaws)
    assert batch.rgb.shape == (5, 20, 24, 3) and batch.rgb.dtype == np.uint8
    assert batch.instance.dtype == np.int32 and batch.category.dtype == np.int32
    for i in range(5):
        one = renderer.render(pos[i : i + 1], yaws[i : i + 1])
        for name in ("rgb", "depth", "instance", "category"):
            np.testing.assert_array_equal(getattr(batch, name)[i], getattr(one, name)[0], err_msg=f"{name} agent {i}")
    no_rgb = renderer.render(pos, yaws, rgb=False)
    assert no_rgb.rgb is None
    np.testing.assert_array_equal(no_rgb.depth, batch.depth)


def test_yaw_periodic_and_ccw(room_scene):
    renderer = Renderer(room_scene, caster_for(room_scene), CameraConfig(width=16, height=16, max_depth=100))
    pos = np.array([[1.0, 1.0, 0.0]] * 3)
    v = renderer.render(pos, np.array([90.0, 450.0, -270.0]))
    np.testing.assert_allclose(v.depth[1], v.depth[0], atol=1e-5)
    np.testing.assert_allclose(v.depth[2], v.depth[0], atol=1e-5)
    # yaw 90 looks along +y: the centre pixel sees the y = 4 wall 3 m away
    assert float(v.depth[0, 8, 8]) == pytest.approx(3.0, abs=1e-3)
    # yaw 0 looks along +x (5 m to the x = 6 wall); yaw 270 along -y (1 m)
    w = renderer.render(pos[:2], np.array([0.0, 270.0]))
    assert float(w.depth[0, 8, 8]) == pytest.approx(5.0, abs=1e-3)
    assert float(w.depth[1, 8, 8]) == pytest.approx(1.0, abs=1e-3)


def test_aws_small_house_renders(aws_scene):
    scene = aws_scene
    renderer = Renderer(scene, caster_for(scene), CameraConfig(width=64, height=64))
    pos = np.array([[-8.425, -0.675, 0.0], [8.225, -2.975, 0.0], [-0.075, -3.725, 0.0], [3.175, 1.975, 0.0]])
    views = renderer.render(pos, np.array([0.0, 90.0, 180.0, 270.0]))
    hit = views.depth > 0
    assert hit.mean() > 0.95
    assert 0 < np.median(views.depth[hit]) < 10
    assert views.depth.max() <= 10.0
    cats = {scene.category_names[c] for c in np.unique(views.category) if c >= 0}
    assert len(cats) >= 5 and {"wall", "floor"} <= cats
    assert views.rgb.std() > 10
    assert len(np.unique(views.rgb.reshape(-1, 3), axis=0)) > 100
    for i in range(4):
        assert views.rgb[i].std() > 5
