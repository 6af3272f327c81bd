"""`fastcheck` gives the reference checker's (`robot`) answers bit for bit: every intermediate is
equal to the reference's, the decisions agree on random and on borderline states, and the known
distances come out."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from arm_states import random_configs
from tasks.reorientation.selfassess import fastcheck as fc
from tasks.reorientation.selfassess import robot as rb
from tasks.reorientation.selfassess import workcell as wc
from tasks.reorientation.selfassess.kinematics import fk_frames


def _configs(n: int, seed: int) -> np.ndarray:
    """Random joint vectors, half of them IK solutions for flange poses in the workspace."""
    return random_configs(n, seed, max_ik=n // 2)


@pytest.mark.parametrize("B", [1, 3, 64, 2000])
def test_geometry_equals_the_reference_bitwise(B):
    F = fk_frames(_configs(B, B))
    p = fc.segments(F)
    assert p.shape == (B, 2 * rb.NUM_LINKS, 3) and p.dtype == np.float64
    p0, p1 = rb.link_segments(F)
    np.testing.assert_array_equal(fc.link_segments(F)[0], p0)
    np.testing.assert_array_equal(fc.link_segments(F)[1], p1)
    gh = rb.GRIPPER_BOXES[:, 1] + 0.01
    R, gc, ext = fc.gripper(F, gh)
    assert R.shape == gc.shape == ext.shape == (B, 3, 3)
    R0, gc0 = rb.gripper_frames(F)
    np.testing.assert_array_equal(R, R0)
    np.testing.assert_array_equal(gc, gc0)
    lo, hi = rb.robot_aabbs(p0, p1, rb.LINK_RADII, R0, gc0, gh)
    np.testing.assert_array_equal(gc - ext, lo[:, rb.NUM_LINKS:])
    np.testing.assert_array_equal(gc + ext, hi[:, rb.NUM_LINKS:])
    # the link segment in a gripper box frame, as robot.self_hits computes it (einsum on a transposed view)
    v = p0[:, 3] - gc0[:, 1]
    ref = np.einsum("nij,nj->ni", np.swapaxes(R0.copy(), -1, -2), v)
    Rn = R0.copy()
    np.testing.assert_array_equal((Rn[:, 0] * v[:, 0:1] + Rn[:, 1] * v[:, 1:2]) + Rn[:, 2] * v[:, 2:3], ref)


def _segments_and_boxes(n: int, seed: int):
    rng = np.random.default_rng(seed)
    p0, p1 = rng.uniform(-0.5, 0.5, (2, n, 3))
    p1[: n // 8] = p0[: n // 8]                                     # points
    p1[n // 8: n // 4, :2] = p0[n // 8: n // 4, :2]                 # axis-parallel segments
    lo = rng.uniform(-0.3, 0.0, (n, 3))
    hi = lo + rng.uniform(0.01, 0.3, (n, 3))
    return p0, p1, lo, hi


@pytest.mark.parametrize("n", [1, 7, 5000])
def test_primitives_equal_the_reference_bitwise(n):
    p0, p1, lo, hi = _segments_and_boxes(n, n)
    d2 = fc.seg_box_dist2(p0, p1, lo, hi)
    assert d2.shape == (n,) and d2.dtype == np.float64
    np.testing.assert_array_equal(d2, rb.seg_box_dist2(p0, p1, lo, hi))
    q0 = lo + 0.3 * (hi - lo)
    q1 = np.where(np.arange(n)[:, None] % 3 == 0, q0 + (p1 - p0) * 0.7, hi)   # a third parallel to p
    np.testing.assert_array_equal(fc.seg_seg_dist2(p0, p1, q0, q1), rb.seg_seg_dist2(p0, p1, q0, q1))
    R = Rotation.random(n, random_state=n).as_matrix()
    h = np.random.default_rng(n).uniform(0.01, 0.1, (n, 3))
    o = fc.obb_aabb_overlap(R, p0 * 0.6, h, lo, hi)
    assert o.dtype == bool and o.shape == (n,)
    np.testing.assert_array_equal(o, rb.obb_aabb_overlap(R, p0 * 0.6, h, lo, hi))


def test_known_distances():
    box = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 1.0]])
    seg = np.array([[2.0, 0.5, 0.5]]), np.array([[3.0, 0.5, 0.5]])
    assert fc.seg_box_dist2(*seg, *box)[0] == 1.0
    diag = np.array([[2.0, 2.0, 0.5]]), np.array([[3.0, 3.0, 0.5]])            # nearest: the corner edge
    assert fc.seg_box_dist2(*diag, *box)[0] == pytest.approx(2.0, abs=1e-15)
    cross = np.array([[-1.0, 0.5, 2.0]]), np.array([[2.0, 0.5, 2.0]])          # passes over the top face
    assert fc.seg_box_dist2(*cross, *box)[0] == 1.0
    assert fc.seg_seg_dist2(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), np.array([[0.5, 1.0, 0]]),
                            np.array([[0.5, 1.0, 1.0]]))[0] == 1.0
    np.testing.assert_array_equal(fc.seg_box_hits(*seg, *box, np.array([1.0])), [False])        # touching: not <
    np.testing.assert_array_equal(fc.seg_box_hits(*seg, *box, np.array([np.nextafter(1.0, 2)])), [True])


def test_seg_box_hits_decides_as_the_exact_test_at_the_boundary():
    p0, p1, lo, hi = _segments_and_boxes(4000, 5)
    d2 = rb.seg_box_dist2(p0, p1, lo, hi)
    rng = np.random.default_rng(6)
    for r2 in (d2, np.nextafter(d2, np.inf), np.nextafter(d2, -np.inf), d2 + rng.normal(0, 1e-7, len(d2)),
               d2 * rng.uniform(0.5, 1.5, len(d2))):
        np.testing.assert_array_equal(fc.seg_box_hits(p0, p1, lo, hi, r2), d2 < r2)


@pytest.mark.parametrize("margin,table", [(0.0, 0.0), (wc.PLAN.body, wc.PLAN.table), (wc.CERT.body, None)])
def test_robot_hits_agrees_with_the_reference_on_random_states(margin, table):
    q = _configs(1500, 7)
    F = fk_frames(q)
    for boxes in (wc.ENV_BOXES[1:], wc.ENV_BOXES[:0], wc.ENV_BOXES[2:4]):
        new = fc.robot_hits(q, boxes, margin, table, F)
        assert new.dtype == bool and new.shape == (len(q),)
        np.testing.assert_array_equal(new, rb.robot_hits(q, boxes, margin, table, F))
        for k in range(0, 40):                                        # small batches too
            np.testing.assert_array_equal(fc.robot_hits(q[k:k + 1], boxes, margin, table),
                                          rb.robot_hits(q[k:k + 1], boxes, margin, table))


def test_robot_hits_agrees_with_the_reference_at_borderline_margins():
    """Per state, the margin where the reference's answer flips (bisection to a few ulps): both
    checkers agree just below and just above it."""
    q = _configs(30, 8)
    lo, hi = np.zeros(len(q)), np.full(len(q), 0.3)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        h = np.array([rb.robot_hits(q[n:n + 1], wc.ENV_BOXES[1:], mid[n], None)[0] for n in range(len(q))])
        lo, hi = np.where(h, lo, mid), np.where(h, mid, hi)
    for m in np.concatenate([lo, hi]):
        for n in range(len(q)):
            a = rb.robot_hits(q[n:n + 1], wc.ENV_BOXES[1:], m, None)
            assert fc.robot_hits(q[n:n + 1], wc.ENV_BOXES[1:], m, None)[0] == a[0]


def test_reference_checker_switch_restores_the_setting():
    assert not wc.REFERENCE_CHECKER
    with wc.reference_checker():
        assert wc.REFERENCE_CHECKER
    assert not wc.REFERENCE_CHECKER
