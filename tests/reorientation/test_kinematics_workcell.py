"""UR5 kinematics round trip and the collision model on known configurations."""

import numpy as np
import pytest

from tasks.reorientation.selfassess import robot as rb
from tasks.reorientation.selfassess import workcell as wc
from tasks.reorientation.selfassess.kinematics import fk, ik, pose_error, wrap
from tasks.reorientation.selfassess.objects import builtin_objects


def test_ik_round_trip_all_solutions():
    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, (2000, 6))
    T = fk(q)
    Q, ok = ik(T)
    assert Q.shape == (2000, 8, 6) and ok.shape == (2000, 8)
    err = pose_error(fk(Q), T[:, None])
    assert np.all(err[ok] < 1e-9), float(err[ok].max())
    dist = np.where(ok, np.abs(wrap(Q - q[:, None])).max(-1), np.inf)
    assert np.all(dist.min(1) < 1e-7)            # the original configuration is among the solutions
    assert ok.sum(1).min() >= 2 and ok.mean() > 0.8


def test_ik_out_of_reach_has_no_solution():
    T = np.eye(4)[None].copy()
    T[0, :3, 3] = (1.5, 0.0, 0.3)
    _, ok = ik(T)
    assert not ok.any()


def _hits_box(q, name):
    q = np.asarray([q], float)
    if name == "table":
        return bool(rb.robot_hits(q, wc.ENV_BOXES[:0], 0.0, table=0.0)[0])
    box = wc.ENV_BOXES[list(wc.ENV_NAMES).index(name)][None]
    return bool(rb.robot_hits(q, box, 0.0, table=None)[0])


def test_known_free_and_colliding_configurations():
    assert not wc.robot_env_collision(wc.HOME[None])[0]
    assert not wc.robot_env_collision(np.array([[0.0, -np.pi / 2, 0, 0, 0, 0]]))[0]      # straight up
    # stretched out along -x at shoulder height: reaches through the back wall
    assert _hits_box([0, 0, 0, 0, 0, 0], "back_wall")
    # shoulder pitched down: the upper arm goes into the table
    assert _hits_box([np.pi / 2, 0.6, 0, 0, 0, 0], "table")
    # elbow folded fully back: forearm / wrist into the upper arm or base
    assert wc.robot_env_collision(np.array([[0.0, -np.pi / 2, np.pi, 0, 0, 0]]))[0]


def test_fcl_gripper_and_carried_object():
    cube = builtin_objects()[0]
    assert cube.name == "cube"
    ch = wc.MeshChecker.build(cube.mesh)
    # gripper straddling the 6 cm cube, fingers open 8.5 cm: free; pushed 4 cm sideways: palm/finger hit
    G = np.eye(4)
    G[:3, :3] = np.diag([1.0, -1.0, -1.0])           # approach -z (from above), closing along y
    G[2, 3] = 0.02
    assert not ch.gripper_hits_object(G @ wc.T_TCP_FLANGE)
    G2 = G.copy()
    G2[1, 3] = 0.04
    assert ch.gripper_hits_object(G2 @ wc.T_TCP_FLANGE)
    # the cube carried by that grasp is clear 30 cm above the table, and hits it when held 1 cm above it
    for z, expected in ((0.30, False), (0.01, True)):
        tcp = np.eye(4)
        tcp[:3, :3] = np.diag([1.0, -1.0, -1.0])
        tcp[:3, 3] = (-0.5, 0.0, z)
        q, ok = ik((tcp @ wc.T_TCP_FLANGE)[None])
        assert ok[0].any()
        assert bool(ch.carried_hits(q[0][ok[0]][:1], G)[0]) == expected
