"""`jitcheck` answers what the reference checker (`robot.robot_hits`) answers, decides almost every
state itself, and hands a batch with an undecided state to `fastcheck` (the reference's bits)."""

import numpy as np
import pytest

from tasks.reorientation.selfassess import jitcheck as jc
from tasks.reorientation.selfassess import robot as rb
from tasks.reorientation.selfassess import workcell as wc
from tasks.reorientation.selfassess.kinematics import fk_frames

ENV = wc.ENV_BOXES[1:]


@pytest.mark.parametrize("margin, table", [(0.010, 0.002), (0.002, 0.0), (0.0, None), (0.03, 0.0)])
def test_decided_states_agree_with_the_reference(margin, table):
    q = np.random.default_rng(int(margin * 1e3)).uniform(-np.pi, np.pi, (20000, 6))
    F = fk_frames(q)
    c = jc.classify(F, ENV, margin, table)
    ref = rb.robot_hits(q, ENV, margin, table=table, F=F)
    assert c.shape == (len(q),) and c.dtype == np.int8
    assert set(np.unique(c)) <= {jc.HIT, jc.CLEAR, jc.UNDECIDED}
    decided = c != jc.UNDECIDED
    assert decided.mean() > 0.999
    np.testing.assert_array_equal(c[decided] == jc.HIT, ref[decided])
    assert 0.2 < ref.mean() < 1.0                   # both answers occur


def test_each_kind_of_test_is_exercised():
    # a hit of the table only, of an obstacle only, of the arm itself only (tables off, no obstacles)
    home = wc.HOME[None]
    assert jc.classify(fk_frames(home), ENV, 0.0, 0.0)[0] == jc.CLEAR
    assert jc.classify(fk_frames(home), ENV, 0.0, 5.0)[0] == jc.HIT          # table raised above the arm
    q = np.random.default_rng(1).uniform(-np.pi, np.pi, (4000, 6))
    F = fk_frames(q)
    selfhit = rb.self_hits(F, 0.0)
    c = jc.classify(F, np.zeros((0, 2, 3)), 0.0, None)
    assert selfhit.any() and not selfhit.all()
    np.testing.assert_array_equal((c == jc.HIT)[c != jc.UNDECIDED], selfhit[c != jc.UNDECIDED])
    only_env = rb.robot_hits(q, ENV, 0.0, table=None, F=F) & ~selfhit
    assert only_env.any() and (c[only_env] != jc.HIT).all()
    assert (jc.classify(F[only_env], ENV, 0.0, None) != jc.CLEAR).all()


def test_axis_aligned_gripper_is_decided():
    # a top-down gripper makes the separating-axis test's cross axes degenerate (R entries ~1e-16
    # against the reference's 1e-12 padding): the relative band still decides them
    q = wc.HOME + np.array([0.3, 0.2, -0.1, 0.0, 0.0, 0.4])
    for dz in np.linspace(-0.4, 0.4, 81):
        F = fk_frames(q[None])
        box = F[0, 6, :3, 3] + np.array([[-0.05, -0.05, dz - 0.02], [0.05, 0.05, dz + 0.02]])
        c = jc.classify(F, box[None], 0.01, None)
        assert c[0] != jc.UNDECIDED
        assert (c[0] == jc.HIT) == rb.robot_hits(q[None], box[None], 0.01, table=None, F=F)[0]


def test_undecided_batch_falls_back_to_the_reference_bits(monkeypatch):
    q = np.random.default_rng(2).uniform(-np.pi, np.pi, (300, 6))
    ref = rb.robot_hits(q, ENV, 0.01, table=0.002)
    np.testing.assert_array_equal(jc.robot_hits(q, ENV, 0.01, 0.002), ref)
    calls = []
    real = jc.fc.robot_hits
    monkeypatch.setattr(jc, "classify", lambda F, *a: np.full(len(F), jc.UNDECIDED, np.int8))
    monkeypatch.setattr(jc.fc, "robot_hits", lambda *a, **k: calls.append(1) or real(*a, **k))
    np.testing.assert_array_equal(jc.robot_hits(q, ENV, 0.01, 0.002), ref)
    assert calls == [1]


def test_warm_compiles_every_kernel():
    jc.warm()
    for kernel in (jc._fk, jc._states, jc._near_states, jc._carried_states):
        assert kernel.signatures                        # compiled (or loaded from the cache) for float64 input


def test_geometry_is_passed_not_frozen():
    # Numba's cache would freeze module globals; the arm model travels as arguments
    body, P0, P1, radii, *_ = jc.GEOMETRY
    np.testing.assert_array_equal(body, rb.LINK_BODY)
    np.testing.assert_array_equal(P0, rb._P0)
    np.testing.assert_array_equal(radii, rb.LINK_RADII)
    assert body.dtype == np.int64 and P0.flags.c_contiguous


def test_compiled_fk_is_numpys_bit_for_bit():
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, (5000, 6))
    q[:1000, 0], q[1000:2000, 3], q[2000:2100] = 0.0, -np.pi / 2, wc.HOME        # exact zeros and right angles
    F = jc.fk_frames(q)
    assert F.shape == (5000, 7, 4, 4) and F.dtype == np.float64
    assert F.view(np.int64).tobytes() == fk_frames(q).view(np.int64).tobytes()   # zero signs included
    assert jc.fk_frames(q[7]).shape == (7, 4, 4)
    np.testing.assert_array_equal(jc.fk_frames(q[7]), fk_frames(q[7]))
    assert jc.fk_exact()


def test_fk_falls_back_to_numpy_where_the_probe_differs(monkeypatch):
    monkeypatch.setattr(jc, "_FK_EXACT", False)
    calls = []
    monkeypatch.setattr(jc.kin, "fk_frames", lambda q: calls.append(len(q)) or fk_frames(q))
    q = np.random.default_rng(5).uniform(-np.pi, np.pi, (9, 6))
    assert jc.fk_frames(q).tobytes() == fk_frames(q).tobytes() and calls == [9]


def test_near_is_the_mesh_prefilter_and_fastchecks_segments():
    from tasks.reorientation.selfassess import fastcheck as fc
    rng = np.random.default_rng(4)
    q = rng.uniform(-np.pi, np.pi, (3000, 6))
    F = fk_frames(q)
    ctr = rng.uniform([-0.8, -0.6, 0.0], [0.0, 0.6, 0.6], (3000, 3))
    rl2 = (rb.LINK_RADII + 0.01 + 0.08) ** 2
    gh = rb.GRIPPER_BOXES[:, 1] + 0.002
    got = jc.near(F, ctr, rl2, gh, 0.08 ** 2)
    assert got is not None
    near_l, near_g, p0, p1 = got
    r0, r1 = fc.link_segments(F)
    assert p0.tobytes() == np.ascontiguousarray(r0).tobytes() and p1.tobytes() == np.ascontiguousarray(r1).tobytes()
    np.testing.assert_array_equal(near_l, wc._seg_point_d2(r0, r1, ctr[:, None]) < rl2)
    R, gc = rb.gripper_frames(F)
    np.testing.assert_array_equal(near_g, wc._obb_point_d2(R, gc, gh, ctr) < 0.08 ** 2)
    assert near_l.any() and (~near_l).any() and near_g.any() and (~near_g).any()
    _, no_grip, *_ = jc.near(F, ctr, rl2, None, 0.08 ** 2)
    assert not no_grip.any()
    # a centre exactly on a threshold is left to the NumPy path
    d2 = wc._seg_point_d2(r0[:1], r1[:1], ctr[:1, None])
    assert jc.near(F[:1], ctr[:1], d2[0], None, 0.0) is None


def _carried_reference(F, T, Ginv, verts, table, lo, hi, rad2):
    W = F[:, 6] @ T @ Ginv
    low = (np.einsum("bj,vj->bv", W[:, 2, :3], verts) + W[:, 2, 3][:, None]).min(1) < table
    d = np.maximum(np.maximum(lo - W[:, None, :3, 3], 0.0), W[:, None, :3, 3] - hi)
    return W, low, np.einsum("bki,bki->bk", d, d) < rad2


def test_carried_is_the_carried_objects_prefilter_with_numpys_poses():
    """The object poses are NumPy's bits (they go on to FCL); the table and box tests agree
    with the reference's, and a value on its threshold is left to the NumPy path."""
    rng = np.random.default_rng(6)
    F = fk_frames(rng.uniform(-np.pi, np.pi, (3000, 6)))
    Ginv = np.linalg.inv(wc.T_FLANGE_TCP @ np.diag([1.0, -1.0, -1.0, 1.0]))
    Ginv[:3, 3] = [0.01, -0.02, 0.03]
    verts = rng.normal(scale=0.04, size=(40, 3))
    lo, hi = ENV[:, 0] - 0.01, ENV[:, 1] + 0.01
    got = jc.carried(F, wc.T_FLANGE_TCP, Ginv, verts, 0.002, lo, hi, 0.09 ** 2)
    assert got is not None
    ref = _carried_reference(F, wc.T_FLANGE_TCP, Ginv, verts, 0.002, lo, hi, 0.09 ** 2)
    assert got[0].view(np.int64).tobytes() == ref[0].view(np.int64).tobytes()
    for a, b in zip(got[1:], ref[1:]):
        np.testing.assert_array_equal(a, b)
        assert a.any() and (~a).any()
    no_table = jc.carried(F, wc.T_FLANGE_TCP, Ginv, None, 0.0, lo, hi, 0.09 ** 2)
    assert not no_table[1].any()
    np.testing.assert_array_equal(no_table[2], ref[2])
    z = (ref[0][0, 2, :3] @ verts.T + ref[0][0, 2, 3]).min()
    assert jc.carried(F[:1], wc.T_FLANGE_TCP, Ginv, verts, float(z), lo, hi, 0.09 ** 2) is None


def test_carried_hits_match_the_reference_checker():
    """`MeshChecker.carried_hits` with the compiled prefilter gives the reference's answers on
    a real object, with and without the table test."""
    from tasks.reorientation.selfassess import feasibility as fz
    from tasks.reorientation.selfassess.objects import get_objects

    od = fz.object_data(get_objects(None)[4])
    rng = np.random.default_rng(7)
    q = wc.HOME + rng.normal(scale=0.8, size=(400, 6))
    for g in range(0, len(od.G), max(1, len(od.G) // 4)):
        for table in (0.0, 0.002, None):
            got = od.checker.carried_hits(q, od.G[g], table=table)
            with wc.reference_checker():
                ref = od.checker.carried_hits(q, od.G[g], table=table)
            np.testing.assert_array_equal(got, ref)
