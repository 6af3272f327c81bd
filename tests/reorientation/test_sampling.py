"""Sample drawing: pose pairs one regrasp can connect, candidates at graspable poses (known answers)."""

import numpy as np

from tasks.reorientation.selfassess import feasibility as fz


def _od(pose_ok, prob=None):
    pose_ok = np.asarray(pose_ok, bool)
    prob = np.full(len(pose_ok), 1 / len(pose_ok)) if prob is None else np.asarray(prob, float)
    return fz.ObjectData(model=None, checker=None, cert_checker=None, S=None, prob=prob, G=None, pose_ok=pose_ok)


# 4 poses, 3 grasps: 0-1 share grasp 0, 1-2 share grasp 1, pose 3 has no usable grasp.
CHAIN = [[1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 0]]


def test_bridge_and_graspable_known_answer():
    od = _od(CHAIN)
    np.testing.assert_array_equal(od.graspable, [True, True, True, False])
    want = np.zeros((4, 4), bool)
    for a, b in [(0, 1), (1, 0), (0, 2), (2, 0), (1, 2), (2, 1)]:   # 0 -> 2 via pose 1
        want[a, b] = True
    np.testing.assert_array_equal(od.bridge, want)


def test_two_poses_without_a_shared_grasp_have_no_pair():
    od = _od([[1, 0], [0, 1]])                                      # the old bowl: up / upside down
    assert not od.bridge.any()
    assert fz.draw_pose_pair(np.random.default_rng(0), od) is None


def test_draw_pose_pair_only_bridged_pairs_with_product_weights():
    od = _od(CHAIN, prob=[0.4, 0.3, 0.2, 0.1])
    rng = np.random.default_rng(0)
    draws = np.array([fz.draw_pose_pair(rng, od) for _ in range(4000)])
    assert od.bridge[draws[:, 0], draws[:, 1]].all()
    # P(0 -> 1) = 0.4 * 0.3 / sum of the bridged products
    w = np.outer(od.prob, od.prob) * od.bridge
    got = np.mean((draws[:, 0] == 0) & (draws[:, 1] == 1))
    assert abs(got - w[0, 1] / w.sum()) < 0.03


def test_candidate_combos_use_allowed_poses_only():
    prob = np.array([0.3, 0.25, 0.2, 0.15, 0.06, 0.04])
    allowed = np.array([True, False, True, True, False, True])
    for seed in range(20):
        poses, yaws = fz.candidate_combos(np.random.default_rng(seed), prob, allowed)
        assert poses.shape == (fz.COMBOS_PER_SPOT,) and yaws.shape == (fz.COMBOS_PER_SPOT,)
        assert allowed[poses].all()
        assert np.all(np.diff(poses) >= 0)                          # sorted by (pose, yaw)
        assert set(poses) == {0, 2, 3, 5}                           # 4 allowed < 5 combos: all used
    # without a mask the old draw is unchanged
    a = fz.candidate_combos(np.random.default_rng(3), prob)
    b = fz.candidate_combos(np.random.default_rng(3), prob, np.ones(6, bool))
    np.testing.assert_array_equal(a[0], b[0]) and np.testing.assert_allclose(a[1], b[1])
