"""The exact collision model: primitives vs FCL, the robot vs an FCL build of the same geometry,
the object prefilter is conservative, and known colliding configurations are rejected."""

import fcl
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from arm_states import random_configs
from tasks.reorientation.selfassess import robot as rb
from tasks.reorientation.selfassess import workcell as wc
from tasks.reorientation.selfassess.kinematics import fk_frames, ik
from tasks.reorientation.selfassess.objects import builtin_objects
from tasks.reorientation.selfassess.verify import Scene

TOL = 1e-6          # FCL's GJK/EPA reports contact within about this distance


def _fcl_dist(a, b) -> float:
    return fcl.distance(a, b, fcl.DistanceRequest(), fcl.DistanceResult())


def test_segment_box_and_segment_segment_distances_are_exact():
    rng = np.random.default_rng(0)
    p0, p1 = rng.uniform(-0.5, 0.5, (2, 300, 3))
    lo = rng.uniform(-0.3, 0.0, (300, 3))
    hi = lo + rng.uniform(0.01, 0.3, (300, 3))
    t = np.linspace(0.0, 1.0, 4001)
    pts = p0[:, None] + t[None, :, None] * (p1 - p0)[:, None]
    brute = np.sqrt(rb._box_d2(pts, lo[:, None], hi[:, None]).min(axis=1))
    np.testing.assert_allclose(np.sqrt(rb.seg_box_dist2(p0, p1, lo, hi)), brute, atol=2e-4)
    assert np.all(np.sqrt(rb.seg_box_dist2(p0, p1, lo, hi)) <= brute + 1e-9)     # never above the true minimum
    q0, q1 = rng.uniform(-0.5, 0.5, (2, 300, 3))
    for k in range(0, 300, 30):
        a = fcl.CollisionObject(fcl.Capsule(1e-9, float(np.linalg.norm(p1[k] - p0[k]))))
        T = wc.capsule_pose(p0[k], p1[k])
        a.setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))
        b = fcl.CollisionObject(fcl.Capsule(1e-9, float(np.linalg.norm(q1[k] - q0[k]))))
        T = wc.capsule_pose(q0[k], q1[k])
        b.setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))
        d = np.sqrt(rb.seg_seg_dist2(p0[k], p1[k], q0[k], q1[k]))
        assert abs(_fcl_dist(a, b) - d) < 1e-5


def test_box_box_separating_axes_match_fcl():
    rng = np.random.default_rng(1)
    for k in range(300):
        R = Rotation.random(random_state=k).as_matrix()
        c, h = rng.uniform(-0.3, 0.3, 3), rng.uniform(0.01, 0.1, 3)
        lo = rng.uniform(-0.3, 0.0, 3)
        hi = lo + rng.uniform(0.01, 0.3, 3)
        a = fcl.CollisionObject(fcl.Box(*(2 * h)), fcl.Transform(R, c))
        b = fcl.CollisionObject(fcl.Box(*(hi - lo)), fcl.Transform(np.eye(3), (lo + hi) / 2))
        d = _fcl_dist(a, b)
        if abs(d) > TOL:
            assert bool(rb.obb_aabb_overlap(R, c, h, lo, hi)) == (d < 0 or fcl.collide(
                a, b, fcl.CollisionRequest(), fcl.CollisionResult()) > 0)


def _random_configs(n: int, seed: int) -> np.ndarray:
    """Random joint vectors, every IK-solvable one of them near the obstacles."""
    return random_configs(n, seed)


def test_numpy_robot_model_agrees_with_fcl_on_random_configurations():
    """Exact both ways: the NumPy model (with its AABB prefilter) never passes a state FCL rejects."""
    q = _random_configs(400, 2)
    hit = wc.robot_env_collision(q, margins=wc.Margins(0.0, 0.0))
    scene = Scene()
    F = fk_frames(q)
    disagree = []
    for n in range(len(q)):
        scene.place_robot(F[n])
        contacts = [c for c in scene.robot_contacts() if c[2] > TOL]
        if bool(contacts) and not hit[n]:
            disagree.append((n, contacts))
        if not scene.robot_contacts() and hit[n]:
            disagree.append((n, "numpy-only"))
    assert 0.2 < hit.mean() < 0.95           # the draw has both kinds
    assert not disagree, disagree[:3]


def test_margin_is_conservative():
    q = _random_configs(300, 3)
    exact = wc.robot_env_collision(q, margins=wc.Margins(0.0, 0.0))
    grown = wc.robot_env_collision(q, margins=wc.PLAN)
    assert np.all(grown[exact])


def test_folded_wrist_is_rejected():
    q = wc.HOME.copy()
    q[4] = np.deg2rad(155.0)                 # the gripper folds back into wrist 1
    assert rb.self_hits(fk_frames(q[None]), 0.0)[0]
    assert wc.robot_env_collision(q[None], margins=wc.CERT)[0]
    q[4] = -np.pi / 2
    assert not wc.robot_env_collision(q[None], margins=wc.CERT)[0]


def test_palm_corner_at_the_shelf_is_rejected():
    """A tilted gripper under the shelf whose palm corner alone reaches 3 mm into the plate."""
    lo, hi = wc.OBSTACLES["shelf"]
    F6 = np.eye(4)
    # approach (flange z) roughly along -x, tilted so that one palm corner is highest
    F6[:3, :3] = Rotation.from_euler("xyz", [25, -75, 35], degrees=True).as_matrix()
    corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    palm = wc.GRIPPER_BOXES[0, 0] + corners * wc.GRIPPER_BOXES[0, 1]          # [8, 3] flange frame
    top = (palm @ F6[:3, :3].T)[:, 2]
    assert np.sum(top > top.max() - 0.005) == 1                                # a single corner on top
    for dz, expect in ((0.003, True), (-0.004, False)):
        F6[:3, 3] = [-0.45, -0.40, lo[2] + dz - top.max()]
        qs, ok = ik(F6[None])
        assert ok.any()
        q = qs[0][ok[0]]
        Fq = fk_frames(q)
        R, gc = rb.gripper_frames(Fq)
        palm_hits = rb.obb_aabb_overlap(R, gc[:, 0], wc.GRIPPER_BOXES[0, 1], lo, hi)
        assert np.all(palm_hits == expect)
        if expect:
            assert np.all(wc.robot_env_collision(q, margins=wc.Margins(0.0, 0.0)))


def test_upper_arm_through_a_held_object_is_rejected():
    """A carried object placed on the real upper arm (13.6 cm off the DH line) is a collision."""
    model = builtin_objects()[0]                                  # cube
    ch = wc.MeshChecker.build(model.mesh, wc.CERT)
    q = wc.HOME.copy()
    q[1] = -np.pi / 3
    F = fk_frames(q[None])
    p0, p1 = rb.link_segments(F)
    W = np.eye(4)
    W[:3, 3] = 0.5 * (p0[0, 2] + p1[0, 2])                      # the upper arm's middle
    G = np.linalg.inv(W) @ F[0, 6] @ wc.T_FLANGE_TCP             # the grasp that holds it there
    assert ch.carried_hits(q[None], G, table=None)[0]
    # the DH line is 13.6 cm away: an object there would not touch it
    W2 = W.copy()
    W2[:3, 3] = W[:3, 3] + 0.2 * F[0, 1, :3, 2]
    G2 = np.linalg.inv(W2) @ F[0, 6] @ wc.T_FLANGE_TCP
    assert not ch.carried_hits(q[None], G2, table=None)[0]


@pytest.mark.parametrize("seed", [0])
def test_object_prefilter_never_skips_a_contact(seed):
    """`MeshChecker.arm_hits_object` (bounding-sphere prefilter, then FCL) vs FCL on every body."""
    model = builtin_objects()[2]
    ch = wc.MeshChecker.build(model.mesh, wc.Margins(0.0, 0.0))
    scene = Scene()
    bvh = ch.obj
    q = _random_configs(300, seed + 5)
    rng = np.random.default_rng(seed)
    F = fk_frames(q)
    hits = 0
    for n in range(len(q)):
        W = np.eye(4)
        W[:3, :3] = Rotation.random(random_state=n).as_matrix()
        W[:3, 3] = F[n, rng.integers(2, 7), :3, 3] + rng.normal(0, 0.06, 3)
        got = ch.arm_hits_object(q[n:n + 1], W, gripper=True)[0]
        scene.place_robot(F[n])
        bvh.setTransform(fcl.Transform(W[:3, :3], W[:3, 3]))
        ref = any(fcl.collide(o, bvh, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
                  for _, o in scene.robot_bodies())
        assert got == ref, n
        hits += ref
    assert 20 < hits < 280
