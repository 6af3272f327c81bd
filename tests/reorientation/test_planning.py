"""Planning: a plan is found in free space, none through a wall; OMPL is reproducible per query seed."""

import numpy as np

from tasks.reorientation.selfassess import workcell as wc
from tasks.reorientation.selfassess.planning import PlannerConfig, PlanStats, edge_valid, interpolate, path_length, plan


def _robot_free(q):
    return ~wc.robot_env_collision(q)


def test_interpolation_resolution():
    q = interpolate(np.zeros(6), np.full(6, 1.0), 0.02)
    assert np.allclose(q[0], 0) and np.allclose(q[-1], 1)
    assert np.abs(np.diff(q, axis=0)).max() <= 0.02 + 1e-12


def test_plan_in_free_space_is_valid():
    goal = np.array([np.pi / 2, -1.2, 1.0, -1.4, -1.57, 0.0])
    assert _robot_free(np.stack([wc.HOME, goal])).all()
    stats = PlanStats()
    path = plan(_robot_free, wc.HOME, goal, seed=3, cfg=PlannerConfig(), stats=stats)
    assert path is not None and np.allclose(path[0], wc.HOME) and np.allclose(path[-1], goal)
    assert all(edge_valid(_robot_free, a, b) for a, b in zip(path[:-1], path[1:]))


def _wall(q):
    """Joint 1 in (-0.2, 0.2) is blocked unless joint 2 is far out: a wall with a gap at the edge."""
    return ~((np.abs(q[:, 0]) < 0.2) & (q[:, 1] < 2.6))


def test_ompl_goes_around_a_wall_and_is_reproducible():
    q0, q1 = np.full(6, -1.0), np.full(6, 1.0)
    assert not edge_valid(_wall, q0, q1)
    s = PlanStats()
    p1 = plan(_wall, q0, q1, seed=11, cfg=PlannerConfig(), stats=s)
    p2 = plan(_wall, q0, q1, seed=11, cfg=PlannerConfig(), stats=s)
    assert p1 is not None and np.array_equal(p1, p2) and s.ompl_calls == 2
    assert np.all(_wall(np.concatenate([interpolate(a, b) for a, b in zip(p1[:-1], p1[1:])])))
    assert path_length(p1) > np.linalg.norm(q1 - q0)


def test_no_plan_through_a_solid_wall():
    def solid(q):
        return ~(np.abs(q[:, 0]) < 0.2)            # splits the bounded joint space in two
    s = PlanStats()
    cfg = PlannerConfig(max_edge_checks=1500)
    assert plan(solid, np.full(6, -1.0), np.full(6, 1.0), seed=5, cfg=cfg, stats=s) is None
    assert s.ompl_calls == 1 and s.ompl_solved == 0
