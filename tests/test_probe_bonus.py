"""The counterfactual bonus probe: every action from a pose, scored by a real bonus, grouped by what it did."""

from __future__ import annotations

import numpy as np
import pytest

from eme_nav.env.core import EnvConfig
from eme_nav.env.explore import ExploreEnv
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError
from eme_nav.jobs.probe_bonus import PROBE_ACTIONS, ProbeConfig, init_source, probe_bonus, probe_transitions, table

HOUSE = "scenes/train/train_000"


def _at_the_wall(scene) -> dict:
    """A pose against the two rooms' west wall, facing it: walked there, so the next forward step is blocked."""
    env = ExploreEnv(scene, EnvConfig())
    env.reset(seed=0, options={"position": (-3.0, -1.0, 0.0), "yaw": 180.0})
    for _ in range(8):
        *_, info = env.step(0)
    return {"scene": str(scene), "position": info["position"], "yaw": 180.0}


def test_a_blocked_step_pays_nothing_and_a_turn_changes_the_view(two_rooms):
    pose = _at_the_wall(two_rooms)
    for name in ("eme-static", "noveld"):
        source = init_source(name)
        env = ExploreVectorEnv(len(PROBE_ACTIONS), str(two_rooms), source.config.env_config(), autoreset=False)
        probe = probe_transitions(source, env, [pose], batch=1)
        kinds = dict(zip(PROBE_ACTIONS, probe["kind"]))
        assert kinds == {0: "forward_blocked", 1: "turn", 2: "turn"}
        bonus = dict(zip(PROBE_ACTIONS, probe["bonus"]))
        assert bonus[0] == 0.0  # the same view twice: no difference (EME-Static), a revisit (NovelD's first visit)
        if name == "eme-static":
            assert bonus[1] > 0 and bonus[2] > 0  # a turned view


def test_the_probe_splits_every_action_from_every_pose_by_move_and_place():
    config = ProbeConfig(scenes=(HOUSE,), poses=12, walk_envs=2, batch=5, turn_angles=(10.0, 30.0))
    result = probe_bonus([init_source("eme-static", resolution=48)], config)
    assert [r["turn_angle"] for r in result["results"]] == [10.0, 30.0]
    for r in result["results"]:
        every = r["all"]
        assert every["turn"]["n"] == 2 * 12 and sum(every[k]["n"] for k in every if isinstance(every[k], dict)) == 36
        for kind in ("turn", "forward_free", "forward_partial", "forward_blocked"):  # the places partition "all"
            assert r["open"][kind]["n"] + r["near_wall"][kind]["n"] == every[kind]["n"]
        assert 0 <= r["near_wall_share"] <= 1 and r["resolution"] == 48
    ten, thirty = (r["all"]["turn"]["mean_bonus"] for r in result["results"])
    assert thirty > ten  # a wider turn changes more of the view
    assert "eme-static at initialisation, 48 px" in table(result)


def test_bad_probe_settings_name_the_flag():
    with pytest.raises(ConfigError, match="near-wall"):
        ProbeConfig(near_wall=0)
    with pytest.raises(ConfigError, match="turn-angles"):
        ProbeConfig(turn_angles=(400.0,))
    with pytest.raises(ConfigError, match="no bonus"):
        init_source("none")
    assert np.isfinite(ProbeConfig().near_wall)
