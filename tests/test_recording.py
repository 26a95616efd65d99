"""Rerun recordings and the pictures that need no Rerun, from the real commands on shipped scenes."""

from __future__ import annotations

import collections
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import rerun as rr
import trimesh

from eme_nav.agents import RandomAgent
from eme_nav.cli import main
from eme_nav.rl.hardware import Hardware
from eme_nav.rl.ppo import PPOConfig
from eme_nav.scene.load import load_scene
from eme_nav.training.config import EnvSettings, EvalSettings, PolicySettings, RunSettings, TrainConfig
from eme_nav.training.evaluate import evaluate
from eme_nav.training.train import train
from eme_nav.viz.rerun_log import MeshDisplayConfig, cluster_vertices, log_scene
from eme_nav.viz.sheets import LABEL_HEIGHT
from eme_nav.viz.topdown import _PATH

SCENE = "scenes/test/test_000"
STEPS, EVERY = 30, 3  # images at steps 0, 3, ..., 30; maps at 0, 10, 20, 30
RERUN = [sys.executable, "-m", "rerun"]


def rrd_rows(path: Path) -> dict[str, int]:
    """Rows logged per entity path, read back with the bundled ``rerun rrd print``."""
    out = subprocess.run([*RERUN, "rrd", "print", str(path)], capture_output=True, text=True, check=True).stdout
    rows: dict[str, int] = collections.Counter()
    for n, entity in re.findall(r"with (\d+) rows \([^)]*\) - (\S+)", out):
        rows[entity] += int(n)
    return rows


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """An EME run of one update (the default bonus, on the default policy: the GRU); read-only."""
    run = tmp_path_factory.mktemp("run")
    cfg = TrainConfig(
        env=EnvSettings(scenes="scenes/train/train_000", num_envs=2, episode_steps=24),
        policy=PolicySettings(recurrent=True),
        ppo=PPOConfig(num_steps=16, num_minibatches=2),
        run=RunSettings(total_steps=2 * 16),
    )
    return train(cfg, run, progress=False, hardware=Hardware(device="cpu", torch_threads=1))


@pytest.fixture(scope="module")
def recording(checkpoint, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rec") / "run.rrd"
    assert (
        main(
            [
                "record",
                "--scene",
                SCENE,
                "--checkpoint",
                str(checkpoint),
                "--agent",
                "random",
                "--episodes",
                "2",
                "--episode-steps",
                str(STEPS),
                "--every",
                str(EVERY),
                "--seed",
                "1",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


def test_recording_verifies_and_holds_every_entity(recording):
    assert subprocess.run([*RERUN, "rrd", "verify", str(recording)], capture_output=True).returncode == 0
    assert not recording.with_name(recording.name + ".tmp").exists()
    rows = rrd_rows(recording)
    assert rows["/world/scene"] == 1  # the mesh, static
    runs = {m.group(1) for e in rows if (m := re.fullmatch(r"/world/(\w+/ep\d+)/agent", e))}
    assert runs == {"eme/ep0", "eme/ep1", "random/ep0", "random/ep1"}  # 2 methods x 2 episodes, distinct paths
    images = len(range(0, STEPS + 1, EVERY))
    for run in runs:
        assert rows[f"/world/{run}/agent"] == STEPS + 1  # a pose per step, step 0 included
        assert rows[f"/world/{run}/trajectory"] == STEPS + 1
        for kind in ("rgb", "depth", "semantic"):
            assert rows[f"/world/{run}/agent/camera/{kind}"] == images
        assert rows[f"/world/{run}/agent/camera"] == 2  # mount transform and pinhole, static
        assert rows[f"/map/{run}"] == 4
        for plot in ("coverage", "explored_m2"):
            assert rows[f"/plots/{plot}/{run}"] == STEPS + 2  # + its static series name
    for ep in ("ep0", "ep1"):  # the checkpoint's bonus and factors, one value per transition
        for plot in ("bonus", "bonus_d_E", "bonus_scale"):
            assert rows[f"/plots/{plot}/eme/{ep}"] == STEPS + 1
        assert f"/plots/bonus/random/{ep}" not in rows
    assert rows["/world"] == 2  # view coordinates and the annotation context


def test_pictures_of_an_evaluation(tmp_path):
    out = tmp_path / "eval"
    assert (
        main(
            [
                "eval",
                "--agent",
                "random",
                "--scenes",
                "scenes/test/test_001",
                "--episodes",
                "1",
                "--episode-steps",
                "60",
                "--quiet",
                "--out",
                str(out),
                "--rerun",
                str(tmp_path / "eval.rrd"),
            ]
        )
        == 0
    )
    assert subprocess.run([*RERUN, "rrd", "verify", str(tmp_path / "eval.rrd")], capture_output=True).returncode == 0
    assert rrd_rows(tmp_path / "eval.rrd")["/world/random/ep0/agent"] == 61
    # the map: a figure with the trajectory drawn (test_viz checks its title, legend and scale bar)
    image = cv2.imread(str(out / "maps" / "test_001_ep0.png"))[..., ::-1]
    assert image.shape[0] > 500 and len(np.unique(image.reshape(-1, 3), axis=0)) > 50
    assert (np.abs(image.astype(int) - _PATH[::-1]).sum(-1) < 30).sum() > 20  # the trajectory is drawn
    # the contact sheet: frames at steps 0, 50 and 60 (the last) at 64 px, enlarged to 128 px
    sheet = cv2.imread(str(out / "sheets" / "test_001_ep0.png"))
    assert sheet.shape[:2] == (128 + LABEL_HEIGHT, 3 * 128)
    assert len(np.unique(sheet.reshape(-1, 3), axis=0)) > 50
    plot = cv2.imread(str(out / "coverage" / "test_001.png"))
    assert plot is not None and plot.shape[0] > 200 and len(np.unique(plot.reshape(-1, 3), axis=0)) > 20


def test_contact_sheet_grid(tmp_path):
    settings = EvalSettings(scenes="scenes/test/test_001", episodes=1, episode_steps=70)
    evaluate(RandomAgent(), settings, TrainConfig().env_config(), out=tmp_path, progress=False, sheet_every=10)
    sheet = cv2.imread(str(tmp_path / "sheets" / "test_001_ep0.png"))
    assert sheet.shape[:2] == (2 * (128 + LABEL_HEIGHT), 6 * 128)  # 8 frames (0, 10, ..., 70) in rows of 6


def test_display_mesh_drops_the_ceiling_and_decimates():
    scene = load_scene(SCENE)
    rec = rr.RecordingStream("test")
    rec.memory_recording()
    above = (scene.vertices[scene.faces][:, :, 2].min(1) > 2.0).sum()
    assert above > 0
    assert log_scene(rec, scene, 0.0, MeshDisplayConfig(ceiling_cut=2.0)) == scene.num_triangles - above
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=2.0)
    v, f, kept = cluster_vertices(sphere.vertices.astype(np.float32), sphere.faces, 5_000)
    assert 1_000 < len(f) <= 5_000 and len(kept) == len(f)
    assert np.abs(np.linalg.norm(v, axis=1) - 2.0).max() < 0.1  # still the same sphere


def test_bad_inputs_are_typed_errors(tmp_path, capsys, monkeypatch, recording):
    out = tmp_path / "x.rrd"
    assert main(["record", "--scene", SCENE, "--out", str(out)]) == 2
    assert "--checkpoint" in capsys.readouterr().err
    assert (
        main(["record", "--scene", SCENE, "--checkpoint", str(tmp_path / "nope" / "ckpt.pt"), "--out", str(out)]) == 2
    )
    assert "nope/ckpt.pt" in capsys.readouterr().err
    assert (
        main(
            ["record", "--scene", SCENE, "--agent", "random", "--agent", "frontier", "--label", "a", "--out", str(out)]
        )
        == 2
    )
    assert "--label" in capsys.readouterr().err
    assert main(["record", "--scene", SCENE, "--agent", "random", "--out", str(tmp_path / "x.mp4")]) == 2
    assert ".rrd" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing half-written
    with pytest.raises(SystemExit):  # eval evaluates exactly one method
        main(["eval", "--checkpoint", "a/ckpt.pt", "--agent", "random"])
    capsys.readouterr()
    assert main(["view", str(tmp_path / "missing.rrd")]) == 2
    assert "missing.rrd" in capsys.readouterr().err
    (tmp_path / "junk.rrd").write_bytes(b"not a recording")
    assert main(["view", str(tmp_path / "junk.rrd")]) == 2
    assert "junk.rrd" in capsys.readouterr().err
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert main(["view", str(recording)]) == 2
    err = capsys.readouterr().err
    assert "--web" in err and "http://127.0.0.1:9090/" in err


def test_a_goal_task_records_its_goal_distance_and_success(tmp_path):
    from eme_nav.cli import main

    out = tmp_path / "goal.rrd"
    code = main(["record", "--scene", "scenes/test/test_001", "--task", "pointgoal", "--agent", "shortest-path",
                 "--episodes", "1", "--resolution", "32", "--out", str(out)])  # fmt: skip
    rows = rrd_rows(out)
    assert code == 0 and rows["/world/shortest-path/ep0/goal"] >= 1
    assert rows["/plots/success/shortest-path/ep0"] > 2 and rows["/plots/distance_to_goal/shortest-path/ep0"] > 2
