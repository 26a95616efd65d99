"""Geodesic distances to goals on analytic rooms with known shortest paths."""

from __future__ import annotations

import numpy as np
import pytest
from meshes import box, room
from test_navmap import CELL, R, build

from eme_nav.errors import ConfigError, NavigationError
from eme_nav.scene.navmap import NavMap
from eme_nav.sim.geodesic import Geodesics


def _l_room() -> NavMap:
    """L = [0,1]x[0,6] ∪ [0,6]x[0,1], walls everywhere else."""
    return build([
        box((-0.1, -0.1, -0.2), (6.1, 6.1, 0.0)),
        box((1.0, 1.0, 0), (6.1, 6.1, 2.5)),
        box((-0.1, -0.1, 0), (0, 6.1, 2.5)),
        box((0, -0.1, 0), (6.1, 0, 2.5)),
        box((6.0, 0, 0), (6.1, 1.0, 2.5)),
        box((0, 6.0, 0), (1.0, 6.1, 2.5)),
    ])  # fmt: skip


def _divided(door: bool) -> NavMap:
    """Two 3 x 3 m rooms side by side, the wall at x = 3 with a doorway at y 1.0-1.9 or none."""
    wall = [box((2.95, 0, 0), (3.05, 1.0, 2.5)), box((2.95, 1.9, 0), (3.05, 3, 2.5))] if door else [
        box((2.95, 0, 0), (3.05, 3, 2.5))
    ]  # fmt: skip
    return build(room(0, 0, 6, 3) + wall)


def _centre(nav: NavMap, p) -> np.ndarray:
    """The point's cell centre on the floor (distances are between cell centres)."""
    return nav.snap(np.array([*p[:2], 0.0]))


@pytest.mark.parametrize("angle", [0.0, 13.3, 26.6, 36.0, 45.0, 63.4])  # 13.3° and 36°: the worst, between moves
def test_in_the_open_the_geodesic_is_within_three_percent_of_the_straight_line(angle):
    nav = build(room(0, 0, 8, 8))
    a = _centre(nav, (1.0, 1.0))
    b = _centre(nav, a[:2] + 5.5 * np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))]))
    straight = np.linalg.norm(a[:2] - b[:2])
    d = Geodesics(nav).distance(a, b)
    assert straight - 1e-9 <= d <= 1.0276 * straight  # the 8-neighbour octile metric runs up to 8.2 % long
    assert d == pytest.approx(Geodesics(nav).distance(b, a))


def test_around_the_inner_corner_of_an_l_shaped_room():
    nav = _l_room()
    a, b = _centre(nav, (0.5, 5.5)), _centre(nav, (5.5, 0.5))
    corner = np.array([1.0 - R, 1.0 - R])  # the agent's centre rounds the inner corner here
    analytic = np.linalg.norm(a[:2] - corner) + np.linalg.norm(corner - b[:2])
    geo = Geodesics(nav)
    d = geo.distance(a, b)
    assert d > 1.3 * np.linalg.norm(a[:2] - b[:2])  # far longer than the straight line through the wall
    assert analytic - 2 * CELL <= d <= 1.0276 * analytic + 2 * CELL  # the corner is rounded on whole cells
    path = geo.to_point(b).path(nav, a)
    s = nav.storeys[0]
    assert s.navigable[path[:, 0], path[:, 1]].all()
    assert tuple(path[0]) == tuple(nav.world_to_cell(a)) and tuple(path[-1]) == tuple(nav.world_to_cell(b))
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= np.sqrt(5) + 1e-9 and steps.sum() * CELL == pytest.approx(d)


def test_a_wall_with_a_door_leads_the_path_through_the_door_and_a_full_wall_blocks_it():
    a, b = (1.0, 2.6, 0.0), (5.0, 2.6, 0.0)
    opened = _divided(door=True)
    geo = Geodesics(opened)
    d = geo.distance(_centre(opened, a), _centre(opened, b))
    # the agent's centre rounds the doorway's upper post on both faces of the 0.1 m wall
    near, far = np.array([2.95 - R, 1.9 - R]), np.array([3.05 + R, 1.9 - R])
    analytic = np.linalg.norm(np.array(a[:2]) - near) + np.linalg.norm(far - near) + np.linalg.norm(far - b[:2])
    assert analytic - 2 * CELL <= d <= 1.0276 * analytic + 2 * CELL
    path = geo.to_point(_centre(opened, b)).path(opened, _centre(opened, a))
    at_wall = opened.cell_to_world(path)[np.abs(opened.cell_to_world(path)[:, 0] - 3.0) < 0.06]
    assert at_wall.size and np.all((at_wall[:, 1] > 1.0) & (at_wall[:, 1] < 1.9))  # through the doorway
    closed = _divided(door=False)
    geo = Geodesics(closed)
    assert geo.distance(_centre(closed, a), _centre(closed, b)) == np.inf
    assert geo.to_point(_centre(closed, b)).path(closed, _centre(closed, a)).shape == (0, 2)


def test_several_goal_cells_give_the_distance_to_the_nearest():
    nav = _divided(door=True)
    geo = Geodesics(nav)
    goals = [_centre(nav, (0.6, 0.6)), _centre(nav, (5.4, 0.6))]
    cells = np.array([nav.world_to_cell(g) for g in goals])
    both = geo.to_cells(0, cells)
    one, other = geo.to_point(goals[0]), geo.to_point(goals[1])
    np.testing.assert_allclose(both.distance, np.minimum(one.distance, other.distance))
    assert both.distance[tuple(cells[0])] == both.distance[tuple(cells[1])] == 0


def test_another_storey_is_unreachable_and_fields_are_cached():
    nav = build(room(0, 0, 5, 4, z=0.0, h=3.0) + room(0, 0, 5, 4, z=3.2, h=2.8) + [box((-0.1, -0.1, 6.0),
                (5.1, 4.1, 6.2))])  # fmt: skip
    geo = Geodesics(nav, cache_size=2)
    goal = nav.snap(np.array([2.0, 2.0, 3.2]))
    field = geo.to_point(goal)
    assert field.storey == 1 and field.distance_at(nav, nav.snap(np.array([2.0, 2.0, 0.0]))) == np.inf
    assert geo.to_point(goal) is field  # the same goal: the same field, not computed again
    geo.to_point(nav.snap(np.array([1.0, 1.0, 3.2])))
    geo.to_point(nav.snap(np.array([1.0, 1.0, 0.0])))
    assert geo.to_point(goal) is not field  # the two used since pushed it out


def test_a_goal_off_the_navigable_floor_is_refused():
    nav = _divided(door=True)
    with pytest.raises(NavigationError, match="not on a navigable cell"):
        Geodesics(nav).to_point(np.array([3.0, 0.5, 0.0]))  # inside the wall


# ----------------------------------------------------------------------------- episodes and their metrics


def test_spl_and_soft_spl_by_hand():
    from eme_nav.sim.navigation import soft_spl, spl

    assert spl(True, 4.0, 5.0) == pytest.approx(0.8) and spl(True, 4.0, 3.9) == 1.0 and spl(False, 4.0, 4.0) == 0.0
    assert soft_spl(1.0, 4.0, 8.0) == pytest.approx(0.75 * 0.5)  # closed 3 of the 4 m, on a path twice the shortest
    assert soft_spl(6.0, 4.0, 2.0) == 0.0  # ended farther than it started
    assert spl(True, 0.0, 0.0) == soft_spl(0.0, 0.0, 0.0) == 1.0  # started on the goal and stayed


def test_episodes_follow_habitats_rules_and_repeat_with_the_seed():
    from eme_nav.sim.navigation import EpisodeRules, island_radius, sample_pointgoal_episode

    nav = _divided(door=True)
    geo = Geodesics(nav)
    rules = EpisodeRules(min_geodesic=2.0, max_geodesic=6.0, min_island_radius=1.0)
    rng = np.random.default_rng(0)
    episodes = [sample_pointgoal_episode(nav, geo, rng, rules) for _ in range(60)]
    d = np.array([e.geodesic_distance for e in episodes])
    assert np.all((d >= 2.0) & (d <= 6.0))
    for e in episodes[:10]:
        assert e.geodesic_distance == geo.distance(e.start, e.goal) and nav.is_navigable(e.start)
        assert e.euclidean_distance == pytest.approx(np.linalg.norm(e.start - e.goal)) and 0 <= e.yaw_deg < 360
    ratio = d / np.array([e.euclidean_distance for e in episodes])
    # in two rooms most pairs see each other (ratio ~1); the rule keeps few of them
    drawn = []
    while len(drawn) < 300:
        a, b = nav.sample_navigable_point(rng), nav.sample_navigable_point(rng)
        g = geo.distance(a, b)
        if 2.0 <= g <= 6.0:
            drawn.append(g / np.linalg.norm(a - b))
    assert np.mean(np.array(drawn) < 1.1) > 0.6 and np.mean(ratio < 1.1) < 0.5 * np.mean(np.array(drawn) < 1.1)
    again = sample_pointgoal_episode(nav, geo, np.random.default_rng(0), rules)
    np.testing.assert_array_equal(again.start, episodes[0].start)
    np.testing.assert_array_equal(again.goal, episodes[0].goal)
    assert island_radius(nav, episodes[0].start) == pytest.approx(np.hypot(3 - R, 1.5 - R), abs=2 * CELL)


def test_a_goal_pool_draws_episodes_distributed_as_habitats_draw():
    """Training draws goals from a pool reused for 16 attempts each: the episodes' geodesic distances, their
    geodesic / Euclidean ratios and where their goals and starts lie are distributed as under habitat's
    one-goal-per-episode draw, and every episode keeps the rules. A pooled sample's episodes share goals, so
    each two-sample KS distance is held to the 1 % critical value for as many independent draws as it has
    goals."""
    from scipy.stats import ks_2samp

    from eme_nav.sim.navigation import EpisodeRules, GoalPool, sample_pointgoal_episode

    nav = _divided(door=True)
    geo = Geodesics(nav)
    rules = EpisodeRules(min_geodesic=1.0, max_geodesic=6.0, min_island_radius=1.0)
    rng = np.random.default_rng(0)
    habitat = [sample_pointgoal_episode(nav, geo, rng, rules) for _ in range(1500)]
    pool = GoalPool(nav, geo, rules, size=8, reuse=16)
    pooled = [pool.draw(rng) for _ in range(1500)]
    goals = len({e.goal.tobytes() for e in pooled})
    assert 1500 / 16 <= goals <= 1500 / 4  # goals are reused, and fresh ones keep coming
    critical = 1.63 * np.sqrt(1 / len(habitat) + 1 / goals)

    def features(episodes):
        return {
            "geodesic": [e.geodesic_distance for e in episodes],
            "ratio": [e.geodesic_distance / e.euclidean_distance for e in episodes],
            "goal x": [e.goal[0] for e in episodes],
            "start y": [e.start[1] for e in episodes],
        }

    for (name, a), b in zip(features(habitat).items(), features(pooled).values()):
        assert ks_2samp(a, b).statistic < critical, name
    for e in pooled[:50]:
        assert 1.0 <= e.geodesic_distance <= 6.0 and e.geodesic_distance == geo.distance(e.start, e.goal)
    with pytest.raises(ConfigError, match="reuse >= 1"):
        GoalPool(nav, geo, rules, reuse=0)


def test_a_near_field_is_the_field_out_to_its_limit_and_an_episode_completes_it_beyond():
    """A drawn goal's search stops at the range's end (exact within it); an episode whose agent walks beyond
    it takes the whole field then, with the distances the whole field gives."""
    from eme_nav.env.tasks import GoalState

    nav = _l_room()
    geo = Geodesics(nav)
    goal = _centre(nav, (0.5, 5.5))
    near, full = geo.near_point(goal, 3.0), geo.to_point(goal)
    inside = np.isfinite(near.distance)
    np.testing.assert_array_equal(near.distance[inside], full.distance[inside])
    assert inside.any() and np.all(full.distance[inside] <= 3.0) and np.all(full.distance[~inside & np.isfinite(
        full.distance)] > 3.0)  # fmt: skip

    class World:
        navmap = nav

    far = _centre(nav, (5.5, 0.5))
    state = GoalState(near, goal, None, 2.0, 2.0, 2.0, complete=lambda: full)
    assert state.distance_at(World, _centre(nav, (0.5, 4.0))) == full.distance_at(nav, _centre(nav, (0.5, 4.0)))
    assert state.complete is not None  # within the near field: no second search
    assert state.distance_at(World, far) == full.distance_at(nav, far) > 9.0 and state.complete is None
    assert state.full_field() is full


def test_a_distance_range_the_map_cannot_hold_is_a_clear_error():
    from eme_nav.sim.navigation import EpisodeRules, sample_pointgoal_episode

    nav = _divided(door=True)
    with pytest.raises(NavigationError, match=r"geodesic distance in \[20, 30\] m .*lower the distance range"):
        sample_pointgoal_episode(nav, Geodesics(nav), np.random.default_rng(0),
                                 EpisodeRules(min_geodesic=20, max_geodesic=30, max_draws=20))  # fmt: skip
