"""Rerun logging primitives for scenes and agents: the mesh, poses, camera images, the map.

Everything here writes to an explicit :class:`rerun.RecordingStream` (no global Rerun state)
and needs only scene/sim data; the episode loop that drives agents lives in
:mod:`eme_nav.training.record`. Entity paths and the blueprint are described in
``docs/viewing.md``.
"""

from __future__ import annotations

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from eme_nav.render.camera import CameraConfig
from eme_nav.render.renderer import Views
from eme_nav.scene.mesh import Scene
from eme_nav.viz.recording_config import MeshDisplayConfig
from eme_nav.viz.topdown import colorize_ids

# Camera axes (right, down, forward) in the agent's frame (x forward, y left, z up).
_CAMERA_IN_AGENT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def face_colors(scene: Scene) -> np.ndarray:
    """(F, 3) uint8 display colour per face: corner colours' mean times a texture colour.

    A face whose UVs span half its texture or more (a tiled wall or floor) takes the texture's
    mean, so neighbouring faces of one wall do not flicker between texel colours; a smaller
    face (a patch of a scan's texture atlas) samples the texture, box-filtered to 1/8 of its
    size, at its centroid UV.
    """
    color = scene.corner_color.astype(np.float32).mean(1)
    textured = np.flatnonzero(scene.face_material >= 0)
    if textured.size:
        corner_uv = scene.corner_uv[textured]
        uv = corner_uv.mean(1)
        tiled = (corner_uv.max(1) - corner_uv.min(1)).max(1) >= 0.5
        mats = scene.face_material[textured]
        for m in np.unique(mats):
            tex = scene.materials[m].texture
            if tex is None:
                continue
            this = mats == m
            h, w = max(1, tex.shape[0] // 8), max(1, tex.shape[1] // 8)
            small = cv2.resize(tex, (w, h), interpolation=cv2.INTER_AREA).reshape(h, w, -1).astype(np.float32)
            col = np.clip((uv[this, 0] % 1.0) * w, 0, w - 1).astype(np.int64)
            row = np.clip((1.0 - uv[this, 1] % 1.0) * h, 0, h - 1).astype(np.int64)  # v up, as the renderer reads it
            sample = np.where(tiled[this, None], tex.reshape(-1, tex.shape[-1]).mean(0), small[row, col])
            color[textured[this]] *= sample[:, :3] / 255.0
    return np.clip(color, 0, 255).astype(np.uint8)


def cluster_vertices(
    vertices: np.ndarray, faces: np.ndarray, max_triangles: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex-clustering decimation: snap vertices to a grid coarse enough for <= ``max_triangles``.

    Returns (vertices, faces, kept) where ``kept`` indexes the surviving input faces (so their
    colours carry over). A surface of area A keeps about ``2 A / cell²`` triangles, so the cell
    starts at ``sqrt(2 A / max_triangles)`` and grows by 1.25x until the count fits.
    """
    if len(faces) <= max_triangles:
        return vertices, faces, np.arange(len(faces))
    tri = vertices[faces].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    cell = max(np.sqrt(2.0 * area / max_triangles), 1e-3)
    lo = vertices.min(0)
    while True:
        grid = np.floor((vertices - lo) / cell).astype(np.int64)
        dims = grid.max(0) + 1
        _, cluster, counts = np.unique(
            (grid[:, 0] * dims[1] + grid[:, 1]) * dims[2] + grid[:, 2], return_inverse=True, return_counts=True
        )
        cluster = cluster.reshape(-1)
        f = cluster[faces]
        ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        key = np.sort(f[ok], 1)
        n = np.int64(len(counts))
        if n < 2_000_000:  # one face per cell triple, keyed by one int64 (n³ < 2⁶³)
            _, first = np.unique((key[:, 0] * n + key[:, 1]) * n + key[:, 2], return_index=True)
        else:
            _, first = np.unique(key, axis=0, return_index=True)
        kept = np.flatnonzero(ok)[np.sort(first)]
        if len(kept) <= max_triangles:
            centres = np.zeros((len(counts), 3))
            np.add.at(centres, cluster, vertices)
            return (centres / counts[:, None]).astype(np.float32), f[kept].astype(np.int32), kept
        cell *= 1.25


def log_scene(
    rec: rr.RecordingStream,
    scene: Scene,
    floor_height: float,
    config: MeshDisplayConfig = MeshDisplayConfig(),
    path: str = "world/scene",
) -> int:
    """The scene as one static, flat-shaded coloured mesh in the Z-up world; returns its triangle count."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    low = scene.vertices[scene.faces][:, :, 2].min(1)
    keep = np.flatnonzero(low <= floor_height + config.ceiling_cut)
    colors = face_colors(scene)[keep]
    vertices, faces, kept = cluster_vertices(scene.vertices, scene.faces[keep], config.max_triangles)
    colors = colors[kept]
    corners = vertices[faces].reshape(-1, 3)  # unshared corners: one flat colour and normal per face
    tri = corners.reshape(-1, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    rec.log(
        path,
        rr.Mesh3D(
            vertex_positions=corners,
            vertex_normals=np.repeat(normals, 3, 0).astype(np.float32),
            vertex_colors=np.repeat(colors, 3, 0),
        ),
        static=True,
    )
    return len(faces)


def log_categories(rec: rr.RecordingStream, category_names: dict[int, str], path: str = "world") -> None:
    """Class ids of the semantic images (category + 1; 0 is nothing/unlabelled), with names and colours."""
    ids = np.array(sorted(category_names), np.int64)
    colors = colorize_ids(ids)
    infos = [rr.AnnotationInfo(id=0, label="none", color=(0, 0, 0))]
    infos += [
        rr.AnnotationInfo(id=int(c) + 1, label=category_names[int(c)], color=tuple(int(v) for v in col))
        for c, col in zip(ids, colors)
    ]
    rec.log(path, rr.AnnotationContext(infos), static=True)


def log_camera(rec: rr.RecordingStream, agent_path: str, camera: CameraConfig) -> None:
    """The camera's fixed mount on the agent (sensor height, looking along the heading) and its pinhole."""
    cam = f"{agent_path}/camera"
    rec.log(cam, rr.Transform3D(translation=[0.0, 0.0, camera.sensor_height], mat3x3=_CAMERA_IN_AGENT), static=True)
    rec.log(
        cam,
        rr.Pinhole(
            image_from_camera=camera.intrinsics,
            resolution=[camera.width, camera.height],
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=0.5,
        ),
        static=True,
    )


def log_pose(rec: rr.RecordingStream, agent_path: str, position: np.ndarray, yaw_deg: float) -> None:
    """The agent's base pose: a translation and a yaw about +z."""
    rec.log(
        agent_path,
        rr.Transform3D(
            translation=np.asarray(position, np.float32),
            rotation_axis_angle=rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], degrees=float(yaw_deg)),
        ),
    )


def log_views(rec: rr.RecordingStream, agent_path: str, views: Views, i: int, jpeg_quality: int = 85) -> None:
    """Agent ``i``'s RGB (JPEG), depth (float16 metres) and category (class ids) under its camera."""
    if views.rgb is None or views.category is None:
        raise ValueError("log_views needs RGB and semantic views: render them with rgb=True, semantic=True")
    cam = f"{agent_path}/camera"
    rec.log(f"{cam}/rgb", rr.Image(views.rgb[i]).compress(jpeg_quality=jpeg_quality))
    rec.log(f"{cam}/depth", rr.DepthImage(views.depth[i].astype(np.float16), meter=1.0))
    rec.log(f"{cam}/semantic", rr.SegmentationImage((views.category[i] + 1).astype(np.uint16)))


def log_path(
    rec: rr.RecordingStream, path: str, points: np.ndarray, color: tuple[int, int, int], lift: float = 0.05
) -> None:
    """The trajectory so far as a 3D line strip, lifted a little off the floor so it is not hidden in it."""
    pts = np.asarray(points, np.float32) + np.array([0, 0, lift], np.float32)
    rec.log(path, rr.LineStrips3D([pts], colors=[color], radii=[0.03]))


def log_points(rec: rr.RecordingStream, path: str, points: np.ndarray, color: tuple[int, int, int]) -> None:
    """Points (e.g. collisions) at a fixed size."""
    pts = np.asarray(points, np.float32).reshape(-1, 3) + np.array([0, 0, 0.1], np.float32)
    rec.log(path, rr.Points3D(pts, colors=[color], radii=[0.06]))


def log_png(rec: rr.RecordingStream, path: str, rgb: np.ndarray) -> None:
    """An RGB image encoded as PNG (flat-coloured maps compress far better losslessly than as JPEG)."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    rec.log(path, rr.EncodedImage(contents=buf.tobytes(), media_type="image/png"))


def series_name(rec: rr.RecordingStream, path: str, name: str, color: tuple[int, int, int]) -> None:
    """A time series' legend name and colour (static)."""
    rec.log(path, rr.SeriesLines(names=[name], colors=[color], widths=[1.5]), static=True)


def method_color(k: int) -> tuple[int, int, int]:
    """A distinct colour per (method, episode) line, from matplotlib's tab10."""
    tab10 = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ]
    return tab10[k % len(tab10)]


def blueprint(runs: list[str], plots: list[str], bounds: tuple[np.ndarray, np.ndarray]) -> rrb.Blueprint:
    """The default layout: the 3D world left, seen from above the scene's south side (no grid:
    it would hide the floor at z = 0); the camera images (a tab per run) and the maps (a tab per
    run) in the middle; one time-series view per plotted quantity right. The time cursor follows
    the latest step, so a file opens on its episodes' end. The 3D view leaves out the depth and
    semantic images (under a pinhole, depth would be drawn as a point cloud over the scene).

    ``runs`` are ``"{method}/ep{k}"`` names; ``plots`` the quantities under ``/plots``;
    ``bounds`` the scene's (min, max) corners.
    """
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    size = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    eye = rrb.EyeControls3D(
        position=centre + np.array([0.0, -0.6 * size, 0.7 * size]), look_target=centre, eye_up=[0.0, 0.0, 1.0]
    )
    cameras = [
        rrb.Horizontal(
            *[
                rrb.Spatial2DView(origin=f"/world/{r}/agent/camera", contents=f"$origin/{kind}", name=kind)
                for kind in ("rgb", "depth", "semantic")
            ],
            name=r,
        )
        for r in runs
    ]
    maps = [rrb.Spatial2DView(origin=f"/map/{r}", name=f"map {r}") for r in runs]
    series = [rrb.TimeSeriesView(origin=f"/plots/{p}", name=p) for p in plots]
    hidden = [f"- /world/{r}/agent/camera/{kind}" for r in runs for kind in ("depth", "semantic")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                origin="/world",
                name="3D",
                contents=["+ /world/**"] + hidden,
                line_grid=rrb.LineGrid3D(visible=False),
                eye_controls=eye,
            ),
            rrb.Vertical(rrb.Tabs(*cameras, name="cameras"), rrb.Tabs(*maps, name="maps"), row_shares=[1, 2]),
            rrb.Vertical(*series),
            column_shares=[5, 4, 3],
        ),
        rrb.TimePanel(timeline="step", play_state="following", state="collapsed"),
        collapse_panels=True,
    )
