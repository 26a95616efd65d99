"""Top-down map pictures: navigable floor, explored area, trajectory.

Two forms: ``topdown_image``, the bare map at a whole number of pixels per cell (what the Rerun
recording logs every few steps, in a viewer that has its own panels and time line), and
``map_figure``, the same map with a title, a legend, a scale bar and metre axes: the PNGs people
open on their own (``eme-nav topdown``, ``eval --out``, the demo).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from matplotlib.artist import Artist
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from eme_nav.scene.navmap import NavMap

# BGR, for cv2
_WALL = (60, 60, 60)
_FLOOR = (235, 235, 235)
_OTHER_FLOOR = (200, 200, 200)
_EXPLORED = (120, 200, 120)
_PATH = (200, 80, 30)
_START = (40, 160, 40)
_END = (40, 40, 220)
_GOAL = (20, 180, 240)  # gold: the goal, or the view points of the goal category


def topdown_image(
    navmap: NavMap,
    storey: int = 0,
    explored: np.ndarray | None = None,
    path: np.ndarray | None = None,
    explorable: np.ndarray | None = None,
    max_pixels: int = 1200,
) -> np.ndarray:
    """An RGB image of one storey, +y up: navigable cells light, the explorable component
    white, explored cells green, the trajectory blue with its start green and end red."""
    img = _cells(navmap, storey, explored, navmap.storeys[storey].navigable if explorable is None else explorable)
    scale = max(1, min(8, max_pixels // max(navmap.shape)))
    img = np.repeat(np.repeat(img, scale, 0), scale, 1)
    if path is not None and len(path):
        rc = navmap.world_to_cell(np.asarray(path)[:, :2])
        pts = (rc[:, ::-1] * scale + scale // 2).astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, _PATH, max(1, scale // 2), cv2.LINE_AA)
        radius = max(3, scale * 2)
        cv2.circle(img, tuple(int(v) for v in pts[0]), radius, _START, -1, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in pts[-1]), radius, _END, -1, cv2.LINE_AA)
    return np.ascontiguousarray(img[::-1, :, ::-1])  # rows grow with y: flip so +y is up; BGR -> RGB


def map_figure(
    navmap: NavMap,
    storey: int,
    name: str,
    explored: np.ndarray | None = None,
    path: np.ndarray | None = None,
    explorable: np.ndarray | None = None,
    goal: np.ndarray | None = None,
    goal_label: str = "goal",
    shortest: np.ndarray | None = None,
    outcome: str | None = None,
) -> Figure:
    """The map as a figure that needs no caption: titled with ``name`` (scene, episode) and what
    the map measures (coverage ratio and m² with ``explored``, navigable m² without), in world
    metres with a scale bar, with a legend of exactly what is drawn. Without ``explorable`` the
    storey's largest connected floor, where episodes start, is the white part. On a goal task:
    ``goal`` (x, y) points (one: a PointGoal's position; several: the view points of a category's
    objects, labelled ``goal_label``), the ``shortest`` path from the start (x, y points) and the
    episode's ``outcome`` in the title. Save it with ``eme_nav.viz.plots.save_figure``."""
    s = navmap.storeys[storey]
    cell = navmap.config.cell_size
    (h, w), (x0, y0) = navmap.shape, navmap.origin
    floor = s.component == 0 if explorable is None else explorable
    # Laid out by hand, in inches (a layout engine nearly doubled the time per map): the map's longer
    # side 5.5 in, tick labels left and below, the title above, the legend in a column on the right.
    map_w, map_h = 5.5 * w / max(h, w), 5.5 * h / max(h, w)
    left, bottom, top, legend_w = 0.65, 0.5, 0.7, 2.6
    fig_w, fig_h = left + map_w + 0.15 + legend_w, max(bottom + map_h + top, 3.3)
    fig = Figure(figsize=(fig_w, fig_h), dpi=100)
    ax = fig.add_axes((left / fig_w, bottom / fig_h, map_w / fig_w, map_h / fig_h))
    ax.imshow(
        _cells(navmap, storey, explored, floor)[..., ::-1],
        origin="lower",
        interpolation="nearest",
        extent=(x0, x0 + w * cell, y0, y0 + h * cell),
    )
    handles: list[Artist] = [
        Patch(
            fc=_rgb(_FLOOR),
            ec="0.6",
            lw=0.5,
            label="largest connected floor" if explorable is None else "floor reachable from the start",
        )
    ]
    if (s.navigable & ~floor).any():
        handles.append(
            Patch(
                fc=_rgb(_OTHER_FLOOR),
                label="navigable, not connected" if explorable is None else "navigable, not reachable",
            )
        )
    handles.append(Patch(fc=_rgb(_WALL), label="not navigable (walls, furniture)"))
    if explored is not None:
        handles.append(Patch(fc=_rgb(_EXPLORED), label="explored (seen) floor"))
    if goal is not None and len(goal):
        g = np.asarray(goal, float)[:, :2]
        if len(g) == 1:
            handles += ax.plot(*g[0], "*", ms=15, mfc=_rgb(_GOAL), mec="black", mew=0.8, label=goal_label)
        else:
            ax.scatter(g[:, 0], g[:, 1], s=2, marker="s", color=_rgb(_GOAL), alpha=0.5, lw=0)
            handles.append(Patch(fc=_rgb(_GOAL), alpha=0.5, label=goal_label))
    if shortest is not None and len(shortest) > 1:
        xy = np.asarray(shortest, float)[:, :2]
        metres = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
        handles += ax.plot(xy[:, 0], xy[:, 1], "--", color="0.25", lw=1.1, label=f"shortest path, {metres:.1f} m")
    if path is not None and len(path):
        xy = np.asarray(path, float)[:, :2]
        metres = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
        handles += ax.plot(xy[:, 0], xy[:, 1], color=_rgb(_PATH), lw=1.3, label=f"trajectory, {metres:.1f} m")
        for point, colour, label in ((xy[0], _START, "start"), (xy[-1], _END, "end")):
            handles += ax.plot(*point, "o", ms=8, mfc=_rgb(colour), mec="white", mew=1, label=label)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.03, 1), borderaxespad=0, frameon=False, fontsize=9)
    bar = _nice_length(w * cell / 4)
    scale_bar = AnchoredSizeBar(
        ax.transData,
        bar,
        f"scale: {bar:g} m",
        "lower left",
        pad=0,
        borderpad=0,
        sep=4,
        size_vertical=max(h, w) * cell / 100,
        color="black",
        frameon=False,
        fontproperties={"size": 9},
        bbox_to_anchor=(1.03, 0),
        bbox_transform=ax.transAxes,
    )
    ax.add_artist(scale_bar)
    ax.set_xlabel("x (m)", fontsize=9, labelpad=2)
    ax.set_ylabel("y (m)", fontsize=9, labelpad=2)
    ax.tick_params(labelsize=8)
    ax.locator_params(nbins=5)  # few tick labels: text is most of the time a map takes to draw
    where = f", storey {storey} (floor at z = {s.floor_height:.2f} m)" if len(navmap.storeys) > 1 else ""
    if explored is None:
        measure = (
            f"navigable floor {s.area_m2:.1f} m², largest connected {floor.sum() * cell**2:.1f} m² "
            f"({cell * 100:g} cm cells)"
        )
    else:
        seen = (explored & floor).sum()
        measure = (
            f"coverage {seen / max(floor.sum(), 1):.2f}: explored {seen * cell**2:.1f} of "
            f"{floor.sum() * cell**2:.1f} m² explorable"
        )
    if outcome is not None:
        measure = f"{outcome}; {measure}"
    fig.suptitle(f"{name}{where}\n{measure}", fontsize=11, y=1 - 0.08 / fig_h, va="top")
    return fig


def _cells(navmap: NavMap, storey: int, explored: np.ndarray | None, floor: np.ndarray) -> np.ndarray:
    """The map at one pixel per cell, BGR, row 0 at the lowest y; ``floor`` is the white part."""
    s = navmap.storeys[storey]
    img = np.empty((*navmap.shape, 3), np.uint8)
    img[:] = _WALL
    img[s.navigable] = _OTHER_FLOOR
    img[floor] = _FLOOR
    if explored is not None:
        img[explored] = _EXPLORED
    return img


def _rgb(bgr: tuple[int, int, int]) -> tuple[float, ...]:
    """A cv2 colour as matplotlib's."""
    return tuple(v / 255 for v in bgr[::-1])


def _nice_length(metres: float) -> float:
    """The largest 1, 2 or 5 x 10^k not above ``metres``: a scale bar's length."""
    k = 10.0 ** np.floor(np.log10(metres))
    return float(max(m * k for m in (1, 2, 5) if m * k <= metres))


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB image as PNG atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"could not write {path}")
    tmp.replace(path)
    return path


def colorize_ids(ids: np.ndarray) -> np.ndarray:
    """A stable colour per id (``-1``, nothing, is black): for semantic images."""
    ids = np.asarray(ids, np.int64)
    h = ((ids + 1) * 2654435761) & 0xFFFFFF
    rgb = np.stack([(h >> 16) & 255, (h >> 8) & 255, h & 255], -1).astype(np.uint8)
    rgb[ids < 0] = 0
    return rgb
