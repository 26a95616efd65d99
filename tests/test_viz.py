"""Pictures: top-down maps put the trajectory on the floor; plots are real, non-blank PNGs."""

from __future__ import annotations

import cv2
import numpy as np

from eme_nav.env.core import EnvConfig
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.render.camera import CameraConfig
from eme_nav.sim.simulator import SimConfig
from eme_nav.viz.plots import plot_bars, plot_curves
from eme_nav.viz.topdown import _PATH, topdown_image


def test_topdown_trajectory_lies_on_navigable_cells():
    env = ExploreVectorEnv(1, "scenes/test/test_001", EnvConfig(sim=SimConfig(camera=CameraConfig(32, 32))))
    env.reset(seed=0)
    for a in np.random.default_rng(0).integers(0, 3, 120):
        env.step(np.array([a]))
    agent = env.core.sim.agents[0]
    nav = env.core.sim.worlds[agent.world].navmap
    path = np.array(agent.path)
    image = topdown_image(nav, agent.state.storey, agent.coverage.explored(0), path)
    scale = image.shape[0] // nav.shape[0]
    rc = nav.world_to_cell(path[:, :2])
    assert nav.storeys[agent.state.storey].navigable[rc[:, 0], rc[:, 1]].all()
    # the path colour is drawn where the path's cells are (the image is flipped so +y is up)
    rows = (nav.shape[0] - 1 - rc[:, 0]) * scale + scale // 2
    cols = rc[:, 1] * scale + scale // 2
    path_rgb = np.array(_PATH[::-1])
    pix = np.stack([rows, cols], 1)
    radius = max(3, scale * 2) + 2  # the start and end markers are drawn over the path
    away = (np.linalg.norm(pix - pix[0], axis=1) > radius) & (np.linalg.norm(pix - pix[-1], axis=1) > radius)
    assert away.sum() > 10
    near = [np.abs(image[max(r - 2, 0): r + 3, max(c - 2, 0): c + 3].astype(int) - path_rgb).sum(-1).min()
            for r, c in pix[away]]
    assert np.mean(np.array(near) < 60) > 0.9
    explored = agent.coverage.explored(0)
    assert explored.sum() > 0


def test_plots_are_non_blank_pngs(tmp_path):
    curve = plot_curves({"a": np.random.default_rng(0).random((3, 50)).cumsum(1), "b": np.linspace(0, 1, 50)},
                        tmp_path / "curve.png", "step", "coverage", "t")
    bars = plot_bars({"random": (0.3, 0.1), "frontier": (0.9, 0.05)}, tmp_path / "bars.png", "coverage", "t")
    for path in (curve, bars):
        img = cv2.imread(str(path))
        assert img is not None and img.shape[0] > 200 and len(np.unique(img.reshape(-1, 3), axis=0)) > 20
